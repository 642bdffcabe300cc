"""A minimal simulated agent for the runner test: loads the generated config (NodeConfig + sim source) and
publishes, every 0.2 s, one position Measurement at the truth position of the first intruder."""

from __future__ import annotations

import argparse
import time

import numpy as np

from agents.sim.source import ScenarioClock, SimSourceConfig
from agents.sim.world import World
from common.config import load_config
from common.messages import Detection, Measurement, Pose2D
from common.node import Node, NodeConfig


class ProbeConfig(NodeConfig):
    source: SimSourceConfig
    localizer: dict | None = None   # what `dps sim` gives an acoustic agent (the probe stands in for one)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--config", required=True)
    cfg = load_config(p.parse_args(argv).config, ProbeConfig)
    world = World(cfg.source.scenario, cfg.source.seed)
    clock = ScenarioClock(cfg.source)
    seq = 0
    with Node(cfg, role="probe") as node:
        while not node.wait(0.2):
            t = time.time()
            t_s = clock.scenario_time(t)
            people = world.people_at(t_s) if t_s >= 0 else []
            if not people:
                continue
            seq += 1
            z = np.array([people[0].x_m, people[0].y_m])
            node.publish(node.keys.measurement(cfg.agent_id), Measurement(
                agent=cfg.agent_id, seq=seq, t=t, sensor=Pose2D(0.0, 0.0, 0.0),
                detections=[Detection("position", z, np.eye(2) * 0.01)],
                attrs={"sensor_id": cfg.source.sensor, "t_s": t_s}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
