"""A minimal simulated agent for the runner test: loads the generated config (NodeConfig + sim source) and
publishes, every 0.2 s, one position Measurement at the truth position of the first intruder.

Start-up, for the readiness tests: ``DPS_PROBE_READY_DELAY_S`` seconds in state "starting" before "ready";
``DPS_PROBE_FAIL=<reason>`` reports "failed" with that reason and exits 3 instead."""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from agents.sim.source import ScenarioClock, SimSourceConfig, StartSignal
from agents.sim.world import World
from common.config import load_config
from common.messages import Detection, Measurement, Pose2D, ScenarioStart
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
    start = StartSignal(cfg.source)
    with Node(cfg, role="probe") as node:
        node.subscribe(node.keys.sim_start, start.on_start, ScenarioStart)
        delay_s = float(os.environ.get("DPS_PROBE_READY_DELAY_S", "0"))
        node.set_state("starting", f"probe start-up work ({delay_s:g} s)")
        if node.wait(delay_s):
            return 0
        if os.environ.get("DPS_PROBE_FAIL"):
            node.set_state("failed", os.environ["DPS_PROBE_FAIL"])
            return 3
        node.set_state("ready", start.waiting_reason())
        t0 = start.wait(node.stop_event)
        if t0 is None:
            return 0
        clock.start(t0)
        node.set_state("ready")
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
