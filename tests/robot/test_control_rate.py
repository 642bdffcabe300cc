"""The robot's control-loop rate verdict: degraded (in words) below half the configured rate, with hysteresis."""

from agents.robot.main import ControlRate


def _run(c: ControlRate, t0: float, t1: float, hz: float):
    out, t = [], t0
    while t < t1:
        c.step(t)
        out.append((t, *c.assess(t)))
        t += 1.0 / hz
    return out


def test_slow_control_loop_degrades_then_recovers():
    c = ControlRate(20.0)
    assert not any(d for _, d, _ in _run(c, 0.0, 5.0, 20.0))
    v = _run(c, 5.0, 14.0, 6.0)
    first = next(t for t, d, _ in v if d)
    assert 5.0 + c.enter_s <= first <= 5.0 + c.window_s + c.enter_s + 0.5
    assert v[-1][2] == "control loop at 6 of 20 steps/s: the robot reacts late"
    v = _run(c, 14.0, 24.0, 20.0)
    back = next(t for t, d, _ in v if not d)
    assert 14.0 + c.exit_s <= back <= 14.0 + c.window_s + c.exit_s + 0.5
    assert v[-1][1:] == (False, "")


def test_a_short_stall_does_not_degrade():
    c = ControlRate(20.0)
    _run(c, 0.0, 5.0, 20.0)
    stall = _run(c, 5.0, 7.0, 2.0)  # 2 s at 2 Hz: the windowed rate is below 10 Hz for less than enter_s
    assert c.rate_hz(7.0) < 0.5 * c.target_hz
    assert not any(d for _, d, _ in stall + _run(c, 7.0, 12.0, 20.0))
