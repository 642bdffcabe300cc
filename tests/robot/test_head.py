"""The robot's head without a bus (issue 23, items 1, 6, 7): the pan axis, the head config, look_at at the door,
the attention's priorities and the per-block pipeline on the simulated head of the head_talkers scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agents.robot.commands import BehaviourExecutor, CommandHandler
from agents.robot.head.attention import Attention
from agents.robot.head.drive import PanConfig, PanHead, SimPanHead
from agents.robot.head.pipeline import AttentionConfig, HeadConfig, HeadPipeline, HeadPose, HeadResult
from agents.robot.main import RobotConfig
from agents.sim.scenario import load_scenario


# ------------------------------------------------------------------------------------------------ pan axis
def test_pan_axis_limits_speed_and_range():
    head = SimPanHead(PanConfig(pan_min_deg=-60, pan_max_deg=45, max_speed_dps=90, max_accel_dps2=1e4))
    assert isinstance(head, PanHead)
    head.command_pan(120.0)
    assert head.target_deg() == 45.0  # clamped to the range
    head.step(0.25)
    assert head.pan_deg() == pytest.approx(22.5, abs=0.5)  # 90 deg/s (acceleration nearly instant)
    for _ in range(20):
        head.step(0.05)
    assert head.pan_deg() == 45.0 and not head.moving
    head.command_pan(-1e9)
    assert head.target_deg() == -60.0
    with pytest.raises(ValueError, match="target_deg"):
        head.command_pan(float("nan"))
    assert head.target_deg() == -60.0  # a bad target leaves the axis alone
    with pytest.raises(ValueError, match="dt_s"):
        head.step(0.0)


def test_pan_axis_accelerates_and_stops_at_the_target():
    head = SimPanHead(PanConfig(max_speed_dps=100, max_accel_dps2=200))
    head.command_pan(30.0)
    pans = []
    for _ in range(100):
        head.step(0.02)
        pans.append(head.pan_deg())
    rates = np.diff([0.0] + pans) / 0.02
    assert rates.max() <= 100.0 + 1e-6 and np.all(np.diff(rates[:10]) <= 200 * 0.02 + 1e-6)
    assert pans[-1] == 30.0 and max(pans) <= 30.0  # no overshoot


def test_head_config_is_optional_and_validated():
    base = {"agent_id": "robot", "source": {"scenario": "robot_pursuit"}}
    assert RobotConfig.model_validate(base).head is None  # no head: the robot as before
    cfg = RobotConfig.model_validate({**base, "head": {"binaural": {"method": "sig"}, "pan": {"max_speed_dps": 60}}})
    assert cfg.head.binaural.method == "sig" and cfg.head.camera.hfov_deg == 50.0
    with pytest.raises(ValidationError, match="hfov_deg"):
        RobotConfig.model_validate({**base, "head": {"camera": {"hfov_deg": 90}}})  # the 43-60 deg
    with pytest.raises(ValidationError, match="pan_max_deg"):
        PanConfig(pan_min_deg=-0.2, pan_max_deg=0.3)


def test_old_scenarios_have_no_talking_and_head_talkers_does():
    assert all(not p.talking for p in load_scenario("robot_pursuit").intruders)
    sc = load_scenario("head_talkers")
    talk = {p.id: p.talking for p in sc.intruders}
    assert talk["ana"][0].start_s == 5.0 and not talk["ana"][0].lips_only
    assert talk["cem"][0].lips_only


# ------------------------------------------------------------------------------------------------ look_at
class _Beh:
    def __init__(self):
        self.tracks = {4: type("T", (), {"entity": None})()}
        self.planner = type("P", (), {"site": type("S", (), {"x_min_m": 0, "y_min_m": 0, "x_max_m": 8,
                                                              "y_max_m": 6})()})()


def test_look_at_at_the_door():
    started = []
    ex = BehaviourExecutor(_Beh(), lambda: (0.0, 0.0), None, lambda a, rid: started.append((a, rid)))
    h = CommandHandler(ex)
    assert h.handle("l1", "monitor", "look_at", {"bearing_deg": 45.0})[0].state == "accepted"
    assert h.handle("l2", "monitor", "look_at", {"track_id": 4})[0].state == "accepted"
    assert [(a.bearing_deg, a.track_id, rid) for a, rid in started] == [(45.0, None, "l1"), (None, 4, "l2")]
    r = h.handle("l1", "monitor", "look_at", {"bearing_deg": 0.0})  # a repeated id is answered, not run again
    assert r[0].state == "accepted" and len(started) == 2 and h.duplicates == 1
    for rid, args, why in [("b1", {}, "exactly one"), ("b2", {"bearing_deg": 1.0, "track_id": 4}, "exactly one"),
                           ("b3", {"bearing_deg": "1"}, "args.bearing_deg"), ("b4", {"bearing_deg": 1e9}, "360"),
                           ("b5", {"track_id": 9}, "unknown track 9")]:
        rep = h.handle(rid, "monitor", "look_at", args)[0]
        assert rep.state == "refused" and why in rep.detail, (args, rep.detail)
    assert len(started) == 2
    headless = CommandHandler(BehaviourExecutor(_Beh(), lambda: (0.0, 0.0)))
    rep = headless.handle("n1", "monitor", "look_at", {"bearing_deg": 0.0})[0]
    assert rep.state == "refused" and "no head" in rep.detail


# ------------------------------------------------------------------------------------------------ attention
def _res(voices=(), speaking=()):
    return HeadResult(0.0, [], [], list(voices), list(speaking), 60.0)


def test_attention_priorities():
    a = Attention(AttentionConfig(voice_hold_s=2.0, look_hold_s=5.0, speaker_after_goto_s=4.0))
    assert a.on_result(0.0, _res()) is None  # nothing heard: the head stays
    g = a.on_result(0.0, _res(voices=[(1, 40.0, 0.2), (2, -70.0, 0.9)]))
    assert (g.why, g.azimuth_deg, g.stream_id) == ("voice", -70.0, 2)  # the loudest new voice out of view
    g = a.on_result(1.0, _res(speaking=[(2, -66.0, None)]))
    assert g.azimuth_deg == -66.0  # followed while it is held
    g = a.on_result(3.0, _res(voices=[(2, -66.0, 0.9), (1, 40.0, 0.2)]))
    assert (g.why, g.stream_id) == ("voice", 1)  # stream 2 was visited: the next new voice
    g = a.look_at(3.5, "req", azimuth_deg=10.0)
    assert a.on_result(4.0, _res(voices=[(7, 80.0, 5.0)])) is g  # the operator's look_at comes first
    assert a.on_result(9.0, _res()) is None and a.goal is None  # held look_hold_s, then free
    a.goto_done(10.0)
    g = a.on_result(10.5, _res(speaking=[(3, 20.0, None), (5, 30.0, 11)]))
    assert (g.why, g.azimuth_deg, g.stream_id) == ("speaker", 30.0, 5)  # a speaker with a face first
    with pytest.raises(ValueError):
        a.look_at(11.0, "x")


def test_a_voice_turned_to_is_centred_on_its_face():
    """The ears put a voice out of view at 123 deg (reverberation: the talker is at 141.8); once the head has
    turned, her face is in view and its stream speaks: the goal moves to it (within follow_face_deg, 25), while
    a stream without a face that far away is not followed (follow_deg, 15)."""
    a = Attention(AttentionConfig(voice_hold_s=3.0))
    g = a.on_result(0.0, _res(voices=[(4, 123.0, 0.8)]))
    assert (g.why, g.azimuth_deg) == ("voice", 123.0)
    g = a.on_result(0.5, _res(speaking=[(9, 141.8, None)]))
    assert g.azimuth_deg == 123.0  # an audio-only stream 18.8 deg away: another voice, not followed
    g = a.on_result(1.0, _res(speaking=[(9, 141.8, 6)]))
    assert (g.azimuth_deg, g.stream_id) == (141.8, 9)  # her face in view: centred on it
    g = a.on_result(1.5, _res(speaking=[(12, 170.0, 8)]))
    assert g.azimuth_deg == 141.8  # a face 28 deg away is someone else


# ------------------------------------------------------------------------------------------------ pipeline
@pytest.mark.parametrize("hop_s", [0.1, 0.5])
def test_pipeline_on_the_simulated_head_finds_the_talker_and_not_the_false_lips(hop_s):
    """Hops of the head_talkers scenario with the head turned to ana (52 deg left of the robot), 0.1 s (the
    default) and 0.5 s (the earlier block setting): her voice and face become one associated stream that speaks,
    within 1.5 deg of her true bearing; nobody else speaks."""
    from agents.robot.main import _frame_times
    from agents.sim.head_io import open_head
    from agents.sim.world import World

    world = World("head_talkers", 0)
    pose = np.array([4.0, 1.5, math.pi / 2])
    cfg = HeadConfig(block_s=hop_s, camera={"detect_background": False})
    hio = open_head(world, lambda: pose, cfg)
    hio.pan.command_pan(52.0)
    for _ in range(40):
        hio.pan.step(0.05)
    truth = hio.senses.truth_azimuths(10.0)
    pipe = HeadPipeline(cfg)
    speaking, av = [], []
    n_hops = int(round(3.5 / hop_s))
    for k in range(n_hops):
        t = 7.5 + hop_s * (k + 1)
        left, right = hio.senses.ears(t, hop_s)
        ft = _frame_times(t - hop_s, t, cfg.camera.fps)
        frames = [hio.senses.frame(float(x)) for x in ft]
        res = pipe.process(t, left, right, frames, ft, HeadPose(*pose, hio.pan.pan_deg()))
        if t < 8.0 - 1e-9:
            continue  # the first 0.5 s fill the localizer's window
        assert res.level_db > 50.0 and len(res.faces) == 1  # ana's face only (bob and cem are out of view)
        for d in res.detections:
            az = math.degrees(d.z[0]) + 90.0 + hio.pan.pan_deg()
            assert d.R.shape == (1, 1) and d.attrs["kind"] in ("audio", "video", "av")
            if d.attrs["kind"] == "video":
                assert d.R[0, 0] == pytest.approx(math.radians(1.0) ** 2)
            if d.attrs["speaking"]:
                speaking.append(az)
            if d.attrs["kind"] == "av":
                av.append(az)
    # Algorithm I's unseen-source test hears ana's direction (head frame) with the Eq. 6 power of the history
    sources = pipe._sources(0)
    ana_head_deg = truth["ana"] - 90.0 - hio.pan.pan_deg()
    n_audio = sum(len(t) for t, _ in pipe._audio_t)
    assert any(abs(az - ana_head_deg) <= 3.0 for az in sources), (sorted(sources), ana_head_deg)
    assert all(p.shape == (n_audio,) and np.all(p >= 0) for p in sources.values())
    pipe.close()
    assert len(av) >= 3 and all(abs(a - truth["ana"]) <= 1.5 for a in av), (av, truth)
    assert speaking and all(abs(a - truth["ana"]) <= 10.0 for a in speaking), (speaking, truth)


def test_frame_times_of_a_hop_follow_the_camera_grid():
    """The head camera's frames of a hop (t0, t1] lie on its k / fps grid; a hop shorter than a frame period
    still gets its newest frame (the hop's end)."""
    from agents.robot.main import _frame_times

    assert np.allclose(_frame_times(8.0, 8.5, 10.0), [8.1, 8.2, 8.3, 8.4, 8.5])
    assert np.allclose(_frame_times(8.0, 8.1, 10.0), [8.1])
    hops = np.concatenate([_frame_times(8.0 + 0.1 * k, 8.1 + 0.1 * k, 10.0) for k in range(10)])
    assert np.allclose(hops, _frame_times(8.0, 9.0, 10.0)) and len(hops) == 10  # hops: no frame twice or lost
    assert np.allclose(_frame_times(8.02, 8.05, 10.0), [8.05])


def test_background_faces_runs_one_detection_at_a_time():
    """BackgroundFaces: a frame submitted while a detection is in work is refused; the boxes come back once by
    take(); a failing detection is counted and keeps nothing; close() ends the thread."""
    import threading

    from agents.robot.head.pipeline import BackgroundFaces

    gate = threading.Event()

    def detect(img):
        gate.wait(5.0)
        if img[0] < 0:
            raise RuntimeError("bad frame")
        return [(int(img[0]), 0, 10, 10)]

    bg = BackgroundFaces(detect)
    try:
        assert bg.submit(np.array([1]))
        assert not bg.submit(np.array([2]))  # busy: not queued
        assert bg.take() is None
        gate.set()
        assert bg.wait_idle(5.0)
        assert bg.take() == [(1, 0, 10, 10)] and bg.take() is None
        assert bg.submit(np.array([-1])) and bg.wait_idle(5.0)
        assert bg.errors == 1 and bg.take() is None
    finally:
        bg.close()
    bg._thread.join(5.0)
    assert not bg._thread.is_alive() and not bg.submit(np.array([3]))


def test_pipeline_with_the_cascade_in_its_thread_finds_the_face():
    """detect_background (the default): the cascade's boxes come from the face thread and serve later frames;
    after a few hops ana's face is there, as with the cascade in the hop."""
    from agents.robot.main import _frame_times
    from agents.sim.head_io import open_head
    from agents.sim.world import World

    world = World("head_talkers", 0)
    pose = np.array([4.0, 1.5, math.pi / 2])
    cfg = HeadConfig()
    assert cfg.camera.detect_background and cfg.block_s == 0.1
    hio = open_head(world, lambda: pose, cfg)
    hio.pan.command_pan(52.0)
    for _ in range(40):
        hio.pan.step(0.05)
    pipe = HeadPipeline(cfg)
    n_faces = []
    try:
        for k in range(12):
            t = 8.0 + 0.1 * (k + 1)
            left, right = hio.senses.ears(t, 0.1)
            ft = _frame_times(t - 0.1, t, cfg.camera.fps)
            res = pipe.process(t, left, right, [hio.senses.frame(float(x)) for x in ft], ft,
                               HeadPose(*pose, hio.pan.pan_deg()))
            pipe.background.wait_idle(5.0)  # the test waits for each detection; live, hops go on meanwhile
            n_faces.append(len(res.faces))
    finally:
        pipe.close()
    assert n_faces[0] == 0  # the first frame's detection was not back yet
    assert all(n == 1 for n in n_faces[3:]), n_faces


def test_held_face_boxes_follow_the_head_turn():
    """A face box held from a frame taken before the head turned is moved to where that face is now (the camera's
    pinhole model): 10 deg to the left moves a face at the centre to azimuth -10 deg (right); a turn that takes
    it out of view drops it."""
    pipe = HeadPipeline(HeadConfig(camera={"detect_background": False}))
    cam = pipe.camera
    w = 60
    box = (int(round(cam.cx - w / 2)), 100, w, w)
    pipe._kept, pipe._kept_heading_deg = [(box, 0)], 30.0
    pipe._turn_boxes(40.0)
    (x, y, bw, bh), missed = pipe._kept[0]
    assert (y, bw, bh, missed) == (100, w, w, 0)
    assert cam.azimuth_deg(x + w / 2) == pytest.approx(-10.0, abs=0.2)
    pipe._turn_boxes(40.0 + 60.0)  # the face is 70 deg to the right now: out of the 50 deg view
    assert pipe._kept == [] and pipe._kept_heading_deg == 100.0
    pipe.close()


def test_face_closeup_is_centred_and_refuses_a_face_cut_by_the_frame_edge():
    """The close-up puts the face box in its middle (black beyond the frame's edge); a box that reaches past the
    frame (a held box the head's turn moved to the edge) gives no close-up."""
    from agents.robot.head.pipeline import face_closeup

    img = np.full((480, 640, 3), 90, np.uint8)
    img[200:280, 600:640] = 200  # a bright 40 x 80 "face" against the right edge
    c = face_closeup(img, (600, 200, 40, 80), 0.6)
    assert c.shape == (int(80 + 2 * 0.6 * 80), int(40 + 2 * 0.6 * 40), 3)
    h, w = c.shape[:2]
    assert (c[h // 2 - 30:h // 2 + 30, w // 2 - 15:w // 2 + 15] == 200).all()  # the face in the middle
    assert (c[:, -10:] == 0).all()  # beyond the frame: black, not stretched
    inner = face_closeup(img, (300, 200, 40, 80), 0.6)
    assert inner.shape == c.shape and (inner != 0).all()  # inside the frame: no padding
    assert face_closeup(img, (610, 200, 40, 80), 0.6) is None  # 10 px of the box beyond the right edge
    assert face_closeup(img, (-1, 200, 40, 80), 0.6) is None
    assert face_closeup(img, (300, 200, 3, 80), 0.6) is None
