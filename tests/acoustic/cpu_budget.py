"""CPU seconds per second of audio of the acoustic agent's per-block work (issue 18), stage by stage.

    OMP_NUM_THREADS=1 .venv/bin/python -m tests.acoustic.cpu_budget [--scenario one_intruder] [--seconds 20]
        [--start 5] [--behind]

Runs the agent's pipeline in-process exactly as ``agents.acoustic.main`` builds it for a simulated agent
(the config ``dps sim`` writes, agents/sim/runner.py ``agent_config``): SimAudioSource (unpaced) ->
Localizer -> TrackAudio, with one confirmed fused track per intruder at its true position (as the fusion
server would publish, refreshed every block) so the beams run as in the demo. Prints the process CPU
seconds (``time.process_time``) per second of audio for rendering, localization and beams, and their sum.
``--behind 1|2`` runs the work an agent behind real time does (agents/acoustic/realtime.py ``Shedding``).
Not a test (never a timed assertion in the suite): a measurement to read.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def run(scenario: str, seconds: float, start_s: float, behind: int = 0, seed: int = 0) -> dict:
    from agents.acoustic.beamforming.track_audio import open_track_audio
    from agents.acoustic.localization.localize import Localizer
    from agents.acoustic.main import AcousticAgentConfig
    from agents.sim.audio_source import SimAudioSource
    from agents.sim.runner import agent_config
    from agents.sim.source import SimSourceConfig
    from common.messages import Track

    src_cfg = SimSourceConfig(scenario=scenario, seed=seed, sensor="array1", t0_unix=0.0)
    raw = agent_config("acoustic", "array1", "array1", "lab", {}, src_cfg)
    raw.pop("bus", None)
    cfg = AcousticAgentConfig(**raw)
    source = SimAudioSource(cfg.source, block=cfg.block_len, pace=False, quiet=True)
    r = source.renderer.renderer  # the clock started at UNIX 0 put it at the end: back to start_s
    r.sample = int(start_s * source.array.sample_rate_hz) // source.block * source.block
    r._tail = r._tail[:, :0]
    loc = Localizer(source.array, cfg.localizer)
    ta = open_track_audio(cfg, source.array)
    if behind >= 2:
        from agents.acoustic.realtime import reduced_localizer

        loc.cfg = reduced_localizer(cfg.localizer)
    fs = source.array.sample_rate_hz
    world = source.world
    cpu = {"render": 0.0, "localize": 0.0, "beams": 0.0}
    audio_s = 0.0
    n_fix = n_chunks = 0
    while audio_s < seconds:
        c0 = time.process_time()
        x, t = source.read_block()
        if x is None:
            break
        c1 = time.process_time()
        n_fix += len(loc.process(x, t))
        c2 = time.process_time()
        t_s = t - source.clock.t0_unix
        for i, p in enumerate(world.people_at(t_s)):
            ta.update_track(Track(id=i + 1, t=t, x=np.array([p.x_m, p.y_m, p.vx_mps, p.vy_mps]),
                                  P=np.diag([0.05, 0.05, 0.01, 0.01]), status="confirmed"))
        if not behind:  # an agent behind real time sheds the beams first (realtime.Shedding level 1)
            res = ta.process(x, t)
            n_chunks += sum(r.chunk is not None for r in res)
        c3 = time.process_time()
        cpu["render"] += c1 - c0
        cpu["localize"] += c2 - c1
        cpu["beams"] += c3 - c2
        audio_s += x.shape[1] / fs
    per = {k: v / audio_s for k, v in cpu.items()}
    per["total"] = sum(per.values())
    return {"audio_s": audio_s, "cpu_per_audio_s": per, "fixes": n_fix, "chunks": n_chunks,
            "counters": dict(ta.counters)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="one_intruder")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--start", type=float, default=5.0, help="scenario time to start at (s)")
    p.add_argument("--behind", type=int, default=0, choices=(0, 1, 2),
                   help="shedding level of an agent behind real time (1: no beams, 2: also reduced localizer)")
    a = p.parse_args(argv)
    r = run(a.scenario, a.seconds, a.start, a.behind)
    per = r["cpu_per_audio_s"]
    print(f"{a.scenario} {r['audio_s']:.1f} s of audio{f' (behind: shedding level {a.behind})' if a.behind else ''}: "
          f"CPU-s per audio-s render {per['render']:.3f}  localize {per['localize']:.3f}  "
          f"beams {per['beams']:.3f}  total {per['total']:.3f}; fixes {r['fixes']} chunks {r['chunks']} "
          f"{r['counters']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
