"""A minimal DPS agent process for the spine tests, built on the production Node skeleton.

``--mode publish``: publishes one position Measurement every ``--period-s`` (stamped ``node.clock.now()``) and
prints each as a JSON line on stdout. ``--mode receive``: writes every valid Measurement it receives on
``meas/*`` as a JSON line to ``--out``. ``--clock-offset-s`` offsets this process's *local* clock (the NTP
server is untouched), as a badly set machine would be.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from common.codec import to_json_line
from common.config import load_config
from common.messages import Detection, Measurement, Pose2D
from common.node import Node, NodeConfig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--config", required=True)
    p.add_argument("--mode", choices=["publish", "receive"], required=True)
    p.add_argument("--period-s", type=float, default=0.1)
    p.add_argument("--clock-offset-s", type=float, default=0.0)
    p.add_argument("--out")
    args = p.parse_args(argv)
    cfg = load_config(args.config, NodeConfig)
    offset = args.clock_offset_s
    with Node(cfg, role="probe", local_time=lambda: time.time() + offset) as node:
        if args.mode == "receive":
            out = open(args.out, "a", encoding="utf-8")

            def on_meas(msg: Measurement) -> None:
                out.write(to_json_line(msg) + "\n")
                out.flush()

            node.subscribe(node.keys.measurements_all, on_meas, Measurement)
            print("ready", flush=True)
            node.wait()
            out.close()
        else:
            seq = 0
            rng = np.random.default_rng(7)
            print("ready", flush=True)
            while not node.wait(args.period_s):
                seq += 1
                z = rng.normal(size=2)
                msg = Measurement(
                    agent=cfg.agent_id, seq=seq, t=node.clock.now(), sensor=Pose2D(1.0, 2.0, 0.3),
                    detections=[Detection("position", z, np.array([[0.04, 0.01], [0.01, 0.09]]),
                                          {"colours": [[200, 10, 10], [10, 200, 10], [10, 10, 200]]})],
                    attrs={"local_t": time.time() + offset},
                )
                node.publish(node.keys.measurement(cfg.agent_id), msg)
                sys.stdout.write(to_json_line(msg) + "\n")
                sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
