"""The linear array's calibration unit (issue 21, tests/benchmarks/calibrate_localization.py): the 8-talker runs it
scores are bench_real_localization's default run, one room and 4 talkers per RT60, seeded and reproducible."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1] / "benchmarks"


def _calibrate():
    sys.path.insert(0, str(HERE))
    spec = importlib.util.spec_from_file_location("calibrate_localization", HERE / "calibrate_localization.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_draws_are_one_room_and_four_talkers_per_rt60():
    C = _calibrate()
    recs = [dict(room=room, ir=ir, k=k, block=b) for room in C.ROOMS for ir in range(2) for k in range(32)
            for b in range(3)]
    draws = C.benchmark_draws(recs, n_draws=50, seed=0)
    assert len(draws) == 50 * len(C.ROOMS)
    for d in draws:
        rr = [recs[i] for i in d]
        assert len({r["room"] for r in rr}) == 1  # one room per run, as the benchmark
        for ir in range(2):
            talkers = {r["k"] for r in rr if r["ir"] == ir}
            assert len(talkers) == 4  # 4 talkers per RT60
            assert sum(r["ir"] == ir for r in rr) == 4 * 3  # every block of a drawn talker
    again = C.benchmark_draws(recs, n_draws=50, seed=0)
    assert all(np.array_equal(a, b) for a, b in zip(draws, again))  # seeded
    assert not all(np.array_equal(a, b) for a, b in zip(draws, C.benchmark_draws(recs, n_draws=50, seed=1)))
