"""The real-time budget's verdict: degraded with a reason in words when behind, ready again with hysteresis."""
from __future__ import annotations

from agents.vision.budget import BudgetConfig, RealTimeBudget


def _feed(b: RealTimeBudget, t0: float, t1: float, fps: float, dropped_per_frame: int, latency_s: float):
    """Processed frames at ``fps`` from t0 to t1 (monotonic s), assessing after each; returns the verdicts."""
    out, t = [], t0
    while t < t1:
        b.frame(t, dropped_per_frame, latency_s)
        out.append((t, *b.assess(t)))
        t += 1.0 / fps
    return out


def test_keeping_up_is_ready():
    b = RealTimeBudget()
    v = _feed(b, 0.0, 10.0, 15.0, 0, 0.05)
    assert not any(d for _, d, _ in v)
    proc, src = b.rates(10.0)
    assert abs(proc - 15.0) < 0.6 and abs(src - proc) < 1e-9


def test_dropping_most_frames_degrades_after_enter_s_and_recovers_after_exit_s():
    cfg = BudgetConfig()
    b = RealTimeBudget(cfg)
    _feed(b, 0.0, 5.0, 15.0, 0, 0.05)
    v = _feed(b, 5.0, 12.0, 3.0, 4, 0.2)  # 3 of 15 frames/s processed
    first = next(t for t, d, _ in v if d)
    # the window must fill with slow frames (until the share drops below the limit), then enter_s
    assert 5.0 + cfg.enter_s <= first <= 5.0 + cfg.window_s + cfg.enter_s + 0.5
    reason = v[-1][2]
    assert reason == "processing 3 of 15 frames/s; the rest are dropped"
    v = _feed(b, 12.0, 22.0, 15.0, 0, 0.05)
    back = next(t for t, d, _ in v if not d)
    assert 12.0 + cfg.exit_s <= back <= 12.0 + cfg.window_s + cfg.exit_s + 0.5
    assert v[-1][1:] == (False, "")


def test_old_measurements_degrade_with_their_age_in_words_and_a_short_spike_does_not():
    b = RealTimeBudget(BudgetConfig(window_s=1.0))
    _feed(b, 0.0, 2.0, 10.0, 0, 0.1)
    v = _feed(b, 2.0, 3.0, 10.0, 0, 1.5)  # 1 s of old frames: shorter than enter_s
    assert not any(d for _, d, _ in v)
    v = _feed(b, 3.0, 8.0, 10.0, 0, 1.2)
    assert v[-1][1:] == (True, "measurements are 1.2 s old when published")
