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


def test_head_that_skips_its_audio_degrades_in_words_then_recovers():
    """The head's verdict (HeadLoad): degraded while more than a quarter of the last 5 s of hops were skipped,
    the share said in words; ready again below a tenth; a few skipped hops do not degrade."""
    from agents.robot.main import HeadLoad

    h = HeadLoad()
    t = 0.0
    for _ in range(50):  # 5 s of 0.1 s hops, none skipped
        h.hop(t)
        t += 0.1
    assert h.assess(t) == (False, "")
    h.hop(t, 2)  # one catch-up that skipped 2 hops: 2 of about 53 (4 %)
    assert 0.03 < h.skipped_share(t) < 0.05 and not h.assess(t)[0]
    for _ in range(20):  # 10 s of a worker that takes one hop in five
        t += 0.5
        h.hop(t, 4)
    degraded, why = h.assess(t)
    assert degraded and why.startswith("the head cannot keep up with real time: 80 % of its audio skipped")
    for _ in range(40):  # 4 s of every hop taken: the share falls under 10 % once the skips leave the window
        t += 0.1
        h.hop(t)
    assert h.skipped_share(t) > 0.1 and h.assess(t)[0]  # still inside the window: hysteresis
    for _ in range(20):
        t += 0.1
        h.hop(t)
    assert h.skipped_share(t) < 0.1 and h.assess(t) == (False, "")
