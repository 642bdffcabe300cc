"""Audio-visual fusion in two stages (agents/robot/head/av.py, seed 000 Algorithms I and II) on simulated rooms.

The audio side here is a small stand-in made for the test (an STFT interaural-phase unit localizer with the
sphere head's phase table, Eq. 6-style extraction by direction), so these tests exercise av.py with rendered
binaural audio and rendered faces; the seed-000 localizer itself is tested in its own module.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from scipy.signal import stft

from agents.robot.head.av import (AZIMUTH_GRID_DEG, ActivityConfig, FaceInView, audio_only, curve_levels_db, fuse,
                                  max_xcorr, partial_xcorr, speaker_activity, video_curve)
from agents.robot.head.camera import HeadCameraModel
from agents.robot.head.faces import FaceDetector, track_faces
from agents.robot.head.sphere import ear_transfer
from agents.sim.binaural import (BinauralScene, HeadPose, RoomSpec, Talker, render_binaural, speech_envelope_db,
                                 speech_like_signal)
from agents.sim.face_camera import render_frames

FS = 16000
NPERSEG, HOP = 512, 160  # 32 ms windows, 10 ms frames
HEAD = HeadPose(3.0, 1.0, 1.2, heading_deg=90.0)
CAM = HeadCameraModel(640, 480, 50.0)


def _at(az_deg: float, dist_m: float) -> tuple[float, float, float]:
    a = math.radians(HEAD.azimuth_deg + az_deg)
    return (HEAD.x_m + dist_m * math.cos(a), HEAD.y_m + dist_m * math.sin(a), 1.6)


@lru_cache(maxsize=2)
def _ipd_table() -> tuple[np.ndarray, np.ndarray]:
    f = np.fft.rfftfreq(NPERSEG, 1 / FS)
    band = (f >= 150) & (f <= 1400)
    hl, hr = ear_transfer(f[band][:, None], AZIMUTH_GRID_DEG[None, :])
    return band, np.angle(hl * np.conj(hr))  # (bins, 181)


def _units(left, right):
    """Per T-F unit (low band) its azimuth (deg) and energy; frame times (s)."""
    t, X = stft(left, FS, nperseg=NPERSEG, noverlap=NPERSEG - HOP, boundary=None)[1:]
    Y = stft(right, FS, nperseg=NPERSEG, noverlap=NPERSEG - HOP, boundary=None)[2]
    band, table = _ipd_table()
    ipd = np.angle(X[band] * np.conj(Y[band]))  # (bins, frames)
    err = np.abs(np.angle(np.exp(1j * (ipd[:, :, None] - table[:, None, :]))))
    loc = AZIMUTH_GRID_DEG[np.argmin(err, axis=2)]
    energy = np.abs(X[band]) ** 2 + np.abs(Y[band]) ** 2
    # precedence (000 Eq. 5's weighting with Thres_PE = 1): only units louder than the same band 10 ms before,
    # the onsets, whose cues the direct sound dominates
    onset = np.zeros_like(energy, dtype=bool)
    onset[:, 1:] = energy[:, 1:] > 2.0 * energy[:, :-1]
    return t, loc, np.where(onset, energy, 0.0)


def _audio_curve(loc, energy) -> np.ndarray:
    """A(phi): the energy-weighted histogram of unit azimuths, smoothed (a stand-in for 000 Eq. 5)."""
    a = np.bincount((loc + 90).astype(int).ravel(), weights=energy.ravel(), minlength=181)
    k = np.exp(-0.5 * (np.arange(-12, 13) / 4.0) ** 2)
    return np.convolve(a, k / k.sum(), mode="same")


def _extract_power(loc, energy, az_deg, range_deg=8.0) -> np.ndarray:
    """Eq. 6-style: the energy of the units located within ``range_deg`` of the face, per frame."""
    return np.sum(np.where(np.abs(loc - az_deg) < range_deg, energy, 0.0), axis=0)


def _scene(seed: int, rt60_s: float, talker_az=12.0, mute_az=-16.0, occluded=False, duration_s=4.0):
    rng = np.random.default_rng(seed)
    return BinauralScene(RoomSpec(dims_m=(6.0, 6.0, 3.0), rt60_s=rt60_s), HEAD, (
        Talker("talker", _at(talker_az, 2.0), speech_like_signal(duration_s, FS, rng), visible=not occluded),
        Talker("mute", _at(mute_az, 2.2), speech_like_signal(duration_s, FS, rng), speaking=False),
    ), FS)


def _run(scene, duration_s=4.0, seed=0):
    audio = render_binaural(scene, duration_s=duration_s, seed=seed)
    t_a, loc, energy = _units(audio.left, audio.right)
    times, frames, truths = render_frames(scene, duration_s, fps=25.0, camera=CAM, seed=seed)
    series = track_faces(times, FaceDetector(CAM).detect_series(frames, detect_every=5))
    return audio, t_a, loc, energy, times, series


def _truth_active(talker: Talker, seg_start_s: np.ndarray, seg_s: float) -> np.ndarray:
    """A segment is truly active when the talker's own dry signal has a frame within 20 dB of its loudest."""
    tc, lev = speech_envelope_db(talker.signal_pa, FS)
    return np.array([talker.audible and np.any(lev[(tc >= s) & (tc < s + seg_s)] > lev.max() - 20.0)
                     for s in seg_start_s])


@pytest.mark.parametrize("rt60_s", [0.3, 0.5])
def test_algorithm_1_false_lip_movement_inactive_real_talker_active(rt60_s):
    scene = _scene(5, rt60_s)
    audio, t_a, loc, energy, times, series = _run(scene)
    assert len(series) == 2
    ids = {("talker" if s.mean_azimuth_deg() > 0 else "mute"): s for s in series}
    assert abs(ids["talker"].mean_azimuth_deg() - 12.0) < 0.5 and abs(ids["mute"].mean_azimuth_deg() + 16.0) < 0.5
    power = {k: _extract_power(loc, energy, s.mean_azimuth_deg()) for k, s in ids.items()}
    dark = {k: s.mouth_dark_px for k, s in ids.items()}
    cfg = ActivityConfig()
    act = speaker_activity(t_a, power, times, dark, cfg)
    assert len(act["talker"].active) >= 7 and act["talker"].valid.all() and act["mute"].valid.all()
    truth = _truth_active(scene.talkers[0], act["talker"].seg_start_s, cfg.segment_s)
    assert truth.mean() > 0.7  # the scene has speech in most segments
    acc_talker = np.mean(act["talker"].active == truth)
    assert acc_talker >= 6 / 7, (act["talker"].score, truth)
    assert not act["mute"].active.any(), act["mute"].score  # the false lip movement is never taken as speech
    # video alone would be fooled: the mute talker's mouth moves as much as the talker's
    assert np.nanstd(dark["mute"]) > 0.5 * np.nanstd(dark["talker"])


def test_algorithm_1_gates_and_xcorr():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(60)
    assert max_xcorr(x, x, 0) == pytest.approx(1.0)
    assert max_xcorr(x[3:], x[:-3], 5) > 0.95 > max_xcorr(x[3:], x[:-3], 0) + 0.5  # the lag inside the window
    assert max_xcorr(x, np.ones(60), 3) == 0.0  # a still mouth has no correlation
    t_a = np.arange(200) * 0.01
    t_v = np.arange(50) * 0.04
    env = (np.sin(2 * np.pi * 3 * t_a) > 0).astype(float)
    mouth = np.interp(t_v, t_a, env) * 0.2
    act = speaker_activity(t_a, {"a": env + 0.01, "quiet": 0.001 * env + 1e-6}, t_v, {"a": mouth, "quiet": mouth})
    assert act["a"].active.all() and not act["quiet"].active.any()  # 30 dB down: below the audio gate
    hidden = mouth.copy()
    hidden[:] = np.nan
    act = speaker_activity(t_a, {"a": env}, t_v, {"a": hidden})
    assert not act["a"].valid.any() and not act["a"].active.any()
    # two talkers at once (speech-like syllables), each direction with some leakage of the other: both active
    t_s = np.arange(400) * 0.01
    t_m = np.arange(100) * 0.04
    sig = [speech_like_signal(4.0, FS, np.random.default_rng(s)) for s in (41, 42)]
    pw = [np.interp(t_s, *speech_envelope_db(x, FS, 0.01)) for x in sig]  # dB envelopes
    pw = [10.0 ** (p / 10.0) for p in pw]
    mouths2 = [np.interp(t_m, *speech_envelope_db(x, FS)) for x in sig]
    mouths2 = [np.clip((m - m.max() + 30.0) / 30.0, 0.0, 1.0) * 0.2 for m in mouths2]
    act = speaker_activity(t_s, {"a": pw[0] + 0.1 * pw[1], "b": pw[1] + 0.1 * pw[0]}, t_m,
                           {"a": mouths2[0], "b": mouths2[1]})
    assert act["a"].active.mean() >= 7 / 8 and act["b"].active.mean() >= 7 / 8, (act["a"].score, act["b"].score)
    # leakage of a's speech at a silent face whose mouth happens to move much like a's (correlation ~0.8):
    # the normalised correlation alone passes, the exclusive rule sees that the audio follows a's mouth better
    wobble = np.interp(t_v, t_a, env) * 0.2 + 0.1 * np.sin(2 * np.pi * 5.1 * t_v)
    power = {"a": env + 0.01, "m": 0.4 * env + 0.01}
    mouths = {"a": mouth, "m": wobble}
    naive = speaker_activity(t_a, power, t_v, mouths, ActivityConfig(exclusive=False, louder_margin=None))
    assert naive["m"].active.any() and np.nanmin(naive["m"].score) > 0.7
    act = speaker_activity(t_a, power, t_v, mouths)
    assert act["a"].active.all() and not act["m"].active.any()
    with pytest.raises(ValueError, match="audio_power"):
        speaker_activity(t_a, {"a": env[:10]}, t_v, {"a": mouth})
    with pytest.raises(ValueError, match="segment_s"):
        ActivityConfig(segment_s=0.0)


def _bump(centre_deg, width_deg=6.0, height=1.0):
    return height * np.exp(-0.5 * ((AZIMUTH_GRID_DEG - centre_deg) / width_deg) ** 2)


def test_algorithm_2_occluded_face_gives_the_audio_azimuth_in_view_the_face():
    a = _bump(17.0) + _bump(-48.0, height=0.7)  # audio biased by 3 deg from the face at 14.3
    alone = audio_only(a)
    assert [s.azimuth_deg for s in alone] == [17.0, -48.0]
    occluded = fuse(a, [])  # the face is occluded: nothing from the video
    assert [s.azimuth_deg for s in occluded.speakers] == [s.azimuth_deg for s in alone]
    assert np.all(occluded.video == 0.5)
    seen = fuse(a, [FaceInView("p", 14.3, True)])
    top = seen.speakers[0]
    assert top.face_id == "p" and abs(top.azimuth_deg - 14.3) < 1.0
    assert 14.3 <= top.peak_deg <= 17.0 and top.peak_deg < 17.0  # Eq. 10 pulls the peak toward the face
    assert seen.speakers[1].face_id is None and seen.speakers[1].azimuth_deg == -48.0  # no face: audio only
    # an inactive face (false lip movement) is never reported as a speaker; Eq. 8 leaves V at 0.5 there, so an
    # audio peak at it stays an audio-only speaker; with inactive_dip (p = 1 - 0.99) that peak is removed
    faces = [FaceInView("p", 14.3, True), FaceInView("m", -30.0, False)]
    a2 = _bump(17.0) + _bump(-30.0, height=0.9)
    assert [(s.face_id, s.azimuth_deg) for s in fuse(a2, faces).speakers] == [("p", 14.3), (None, -30.0)]
    assert [s.face_id for s in fuse(a2, faces, inactive_dip=True).speakers] == ["p"]
    v = video_curve(faces, sigma_deg=5.0)
    assert v[90 + 14] == pytest.approx(0.5 + 0.49 * math.exp(-0.3 ** 2 / 50), abs=1e-9)
    assert v[90 - 30] == pytest.approx(0.5, abs=1e-9) and v[0] == pytest.approx(0.5, abs=1e-9)
    assert video_curve(faces, sigma_deg=5.0, inactive_dip=True)[90 - 30] == pytest.approx(0.01, abs=1e-9)
    # 000 Fig. 7: a boosted face in view does not push an occluded speaker (0.4 of its audio peak) under the floor
    two = fuse(_bump(17.0) + _bump(-40.0, height=0.4), [FaceInView("p", 14.3, True)])
    assert [(sp.face_id, sp.azimuth_deg) for sp in two.speakers] == [("p", 14.3), (None, -40.0)]
    assert [sp.azimuth_deg for sp in audio_only(_bump(17.0) + _bump(-40.0, height=0.25))] == [17.0]  # under 0.3
    # 000 Fig. 8: two close speakers under one broad audio peak are both found at their faces; a silent face
    # (stage 1: inactive) beside them is not
    close = fuse(_bump(3.0, width_deg=9.0), [FaceInView("l", 9.2, True), FaceInView("r", -3.4, True),
                                            FaceInView("m", -18.0, False)])
    assert sorted((sp.face_id, sp.azimuth_deg) for sp in close.speakers) == [("l", 9.2), ("r", -3.4)]
    far = fuse(_bump(3.0, width_deg=3.0), [FaceInView("l", 9.2, True), FaceInView("x", 40.0, True)])
    assert [sp.face_id for sp in far.speakers] == ["l"]  # no audio at 40 deg: that face is not a speaker
    with pytest.raises(ValueError, match="audio_curve"):
        fuse(np.ones(10), [])


def _speech_pair(seeds=(41, 42)):
    t_s = np.arange(400) * 0.01
    t_m = np.arange(100) * 0.04
    sig = [speech_like_signal(4.0, FS, np.random.default_rng(s)) for s in seeds]
    pw = [10.0 ** (np.interp(t_s, *speech_envelope_db(x, FS, 0.01)) / 10.0) for x in sig]
    mouths = [np.interp(t_m, *speech_envelope_db(x, FS)) for x in sig]
    mouths = [np.clip((m - m.max() + 30.0) / 30.0, 0.0, 1.0) * 0.2 for m in mouths]
    return t_s, t_m, pw, mouths


def test_algorithm_1_leakage_of_an_unseen_louder_source():
    """A false lip movement beside an occluded talker: its direction carries only that talker's leakage (7 dB
    down) and its mouth happens to move much like that talker's speech. Its own audio alone cannot tell; the
    unseen source's audio (an audio peak with no face near it, louder) follows the mouth as well: judged silent.
    A real talker whose louder neighbour is unseen stays active (that neighbour's audio does not follow its
    mouth)."""
    t_s, t_m, pw, mouths = _speech_pair()
    rng = np.random.default_rng(3)
    wobble = mouths[0] + 0.03 * rng.standard_normal(len(t_m))  # the mute mouth, like the unseen talker's
    power = {"m": 0.2 * pw[0] + 1e-4, "b": pw[1] + 0.05 * pw[0]}
    mouth = {"m": wobble, "b": mouths[1]}
    faces = {"m": -10.0, "b": 20.0}
    alone = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(louder_margin=None))
    assert alone["m"].active.mean() > 0.5 and alone["b"].active.mean() >= 7 / 8  # leakage fools the correlation
    src = {5.0: 1.2 * pw[0], 20.0: power["b"]}  # peaks of the audio curve: the occluded talker at 5 deg, b's
    act = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(louder_margin=None), faces, src)
    assert not act["m"].active.any(), act["m"].score
    assert act["b"].active.mean() >= 7 / 8, act["b"].score
    # the source must be louder than the face: the same audio at the face's own level is not judged leakage
    quiet = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(louder_margin=None), faces,
                             {5.0: 0.2 * pw[0] + 1e-4})
    assert np.array_equal(quiet["m"].active, alone["m"].active)
    # a source near a face (within source_sep_deg) is that face's own audio, never leakage
    near = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(louder_margin=None), faces, {-4.0: 1.2 * pw[0]})
    assert np.array_equal(near["m"].active, alone["m"].active)


def test_algorithm_2_reports_an_active_face_under_a_louder_neighbour():
    """Two talkers 12 deg apart, the quieter one's audio only a shoulder on the louder one's peak (no local
    maximum, under the 0.3 floor): stage 1 says both speak, so both are reported at their faces; a silent face
    there is not reported, nor an active face where no audio arrives at all."""
    a = _bump(0.0, width_deg=5.0) + _bump(12.0, width_deg=5.0, height=0.06)
    assert [s.azimuth_deg for s in audio_only(a)] == [0.0]
    both = fuse(a, [FaceInView("loud", 0.4, True), FaceInView("quiet", 12.3, True)])
    assert sorted((s.face_id, s.azimuth_deg) for s in both.speakers) == [("loud", 0.4), ("quiet", 12.3)]
    mute = fuse(a, [FaceInView("loud", 0.4, True), FaceInView("quiet", 12.3, False)])
    assert [(s.face_id, s.azimuth_deg) for s in mute.speakers] == [("loud", 0.4)]
    none = fuse(_bump(0.0, width_deg=3.0), [FaceInView("loud", 0.4, True), FaceInView("far", 30.0, True)])
    assert [s.face_id for s in none.speakers] == ["loud"]
    assert fuse(a, [FaceInView("loud", 0.4, True), FaceInView("quiet", 12.3, True)],
                face_min_rel=0.5).speakers[1:] == []  # with a 50 % floor instead the quiet one is lost


def test_algorithm_2_on_a_rendered_room():
    """Rendered audio and camera: the visible talker's fused azimuth is within 1 degree of its face (and of the
    truth); occluded, it is the audio-only azimuth."""
    for occluded in (False, True):
        scene = _scene(9, 0.4, talker_az=20.0, occluded=occluded, duration_s=2.0)
        audio, t_a, loc, energy, times, series = _run(scene, duration_s=2.0)
        assert len(series) == (1 if occluded else 2)
        a = _audio_curve(loc, energy)
        faces = []
        for s in series:
            az = s.mean_azimuth_deg()
            faces.append(FaceInView("talker" if az > 0 else "mute", az, az > 0))  # stage 1 as in the test above
        fused = fuse(a, faces, sigma_deg=5.0)
        alone = audio_only(a)
        assert abs(alone[0].azimuth_deg - 20.0) <= 5.0  # the stand-in audio is roughly right
        if occluded:
            assert fused.speakers[0].azimuth_deg == alone[0].azimuth_deg
        else:
            assert fused.speakers[0].face_id == "talker"
            assert abs(fused.speakers[0].azimuth_deg - audio.azimuth_deg["talker"]) < 1.0


def test_av_case_scores_a_rendered_room():
    """The benchmark's scoring (av_eval) on one rendered case: the false lip never active, AV error < 1 deg in
    view, and a talker occluded is scored from the audio alone."""
    from agents.robot.head.av_eval import TalkerTruth, av_benchmark_rows, av_case

    scene = _scene(11, 0.4, talker_az=15.0, duration_s=3.0)
    audio, t_a, loc, energy, times, series = _run(scene, duration_s=3.0)
    frame_curves = np.stack([_audio_curve(loc[:, j:j + 1], energy[:, j:j + 1]) for j in range(loc.shape[1])])
    truth = [TalkerTruth(t.id, audio.azimuth_deg[t.id], audio.audible[t.id], audio.lips_move[t.id],
                         audio.visible[t.id] and CAM.in_view(audio.azimuth_deg[t.id])) for t in scene.talkers]
    res = av_case("rt60=0.4 1 talker + false lip", t_a, frame_curves, lambda az: _extract_power(loc, energy, az),
                  times, series, truth)
    assert res.faces_matched == 2 and res.faces_unmatched == 0
    assert res.false_lip_total >= 5 and res.false_lip_correct == res.false_lip_total
    assert len(res.av_err_in_view_deg) >= 5 and max(res.av_err_in_view_deg) < 1.0
    assert res.audio_err_deg and np.mean(res.audio_err_deg) < 6.0
    rows = av_benchmark_rows("stand-in", [res])
    assert len(rows) == 1 and rows[0]["ok"] and rows[0]["activity_acc"] >= 0.97
    assert rows[0]["av_err_in_view_deg"] == pytest.approx(np.mean(res.av_err_in_view_deg))
    with pytest.raises(ValueError, match="audio_curve"):
        av_case("bad", t_a, frame_curves[:, :10], lambda az: np.zeros(len(t_a)), times, series, truth)


def test_av_case_counts_spurious_speakers():
    """A reported speaker more than 5 deg from every talker speaking in its segment is counted as spurious (the
    errors only measure each talker's distance to the nearest reported speaker): one talker at 10 deg, the audio
    curve with a second peak at -40 deg (a reflection, say), no faces: one spurious speaker per segment, audio-only
    and audio-visual alike; the same curve without the second peak has none."""
    from agents.robot.head.av_eval import TalkerTruth, av_benchmark_rows, av_case

    t_a = np.arange(200) * 0.01 + 0.005  # 2 s of 10 ms frames: 4 segments
    t_v = np.arange(50) * 0.04
    truth = [TalkerTruth("t", 10.0, True, True, False)]
    power = lambda az: np.ones(len(t_a))  # noqa: E731 (no face is matched, the power is never used)
    two = np.tile(_bump(10.0) + _bump(-40.0, height=0.6), (len(t_a), 1))
    res = av_case("c", t_a, two, power, t_v, [], truth)
    assert res.fused_segments == 4 and res.audio_spurious == 4 and res.av_spurious == 4
    assert res.av_err_not_in_view_deg == [0.0] * 4
    row = av_benchmark_rows("m", [res])[0]
    assert row["audio_spurious_per_seg"] == pytest.approx(1.0) and row["av_spurious_per_seg"] == pytest.approx(1.0)
    one = av_case("c", t_a, np.tile(_bump(10.0), (len(t_a), 1)), power, t_v, [], truth)
    assert one.audio_spurious == 0 and one.av_spurious == 0


def test_algorithm_1_louder_judged_on_the_audio_curve():
    """A false lip movement between two talkers 12 deg away on each side: its Eq. 6 power gathers both talkers'
    reverberant units and is the loudest face's in every segment, and its mouth moves much like talker a's speech.
    Ordered by that power, no face is louder than the false lip, so no leakage test looks at it and it passes as
    speech; ordered by the Eq. 5 curve (peaks at the two talkers, only their skirts at the false lip) both talkers
    are louder, a's audio follows its mouth better than its own audio does: judged silent. The talkers stay active
    either way."""
    t_s, t_m, pw, mouths = _speech_pair()
    rng = np.random.default_rng(3)
    wobble = mouths[0] + 0.03 * rng.standard_normal(len(t_m))  # the mute mouth, like a's
    power = {"a": pw[0] + 0.1 * pw[1], "m": pw[0] + pw[1] + 1e-4, "b": pw[1] + 0.1 * pw[0]}
    mouth = {"a": mouths[0], "m": wobble, "b": mouths[1]}
    faces = {"a": -12.0, "m": 0.0, "b": 12.0}
    curve = pw[0][:, None] * _bump(-12.0, 3.0) + pw[1][:, None] * _bump(12.0, 3.0)  # (frames, 181)
    by_power = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(), faces)
    assert np.all(by_power["m"].audio_db > np.maximum(by_power["a"].audio_db, by_power["b"].audio_db))
    assert by_power["m"].active.mean() >= 0.5, by_power["m"].score  # fooled
    by_curve = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(), faces, audio_curve=curve)
    assert not by_curve["m"].active.any(), by_curve["m"].score
    for k in ("a", "b"):
        assert by_power[k].active.all() and by_curve[k].active.all(), (k, by_curve[k].score)
    # the curve's level of a direction: its maximum within curve_half_deg, summed over the segment's frames
    lv = curve_levels_db(curve, -10.0, 50, 8, 2)
    assert lv.shape == (8,)
    assert lv[0] == pytest.approx(10 * np.log10(curve[:50, 90 - 12].sum()), abs=1e-9)
    assert curve_levels_db(curve, -10.0, 50, 8, 1)[0] < lv[0]  # -12 deg out of reach: a skirt value
    with pytest.raises(ValueError, match="audio_curve"):
        speaker_activity(t_s, power, t_m, mouth, ActivityConfig(), faces, audio_curve=curve[:10])


@pytest.mark.parametrize("seeds", [(41, 42), (43, 44), (47, 48)])
def test_algorithm_1_the_long_context_does_not_hold_a_talker_who_stopped(seeds):
    """Talker a speaks for 2 s, then keeps moving its lips without a sound (a false lip movement after speech);
    b speaks all along, each direction with 10 % of the other's power. The cross-correlation spans 1.5 s of
    context on each side of a 0.5 s segment, but the decision is per segment: a is silent in every segment after
    it stopped, active at the start; b is active throughout."""
    t_s, t_m, pw, mouths = _speech_pair(seeds)
    speaking = t_s < 2.0
    pa = np.where(speaking, pw[0], 0.0) + 0.1 * pw[1] + 1e-6
    pb = pw[1] + 0.1 * np.where(speaking, pw[0], 0.0)
    ma = np.where(t_m < 2.0, mouths[0], np.roll(mouths[0], 37))  # the lips go on like speech
    act = speaker_activity(t_s, {"a": pa, "b": pb}, t_m, {"a": ma, "b": mouths[1]}, ActivityConfig())
    assert ActivityConfig().context_s == 1.5 and len(act["a"].active) == 8
    assert not act["a"].active[4:].any(), act["a"].score
    assert act["a"].active[:2].all(), act["a"].score
    assert act["b"].active.all(), act["b"].score


def test_algorithm_1_own_voice_partial_correlation():
    """The partial correlation: with no controls it is the correlation; two series that share only a control's
    part do not correlate once it is regressed out, one with a part of its own does."""
    rng = np.random.default_rng(7)
    c, x, y = (np.convolve(rng.standard_normal(400), np.ones(5) / 5, mode="same") for _ in range(3))
    assert partial_xcorr(c + x, c + y, [], 0) == pytest.approx(max_xcorr(c + x, c + y, 0), abs=1e-9)
    assert max_xcorr(c + 0.5 * x, c + 0.5 * y, 0) > 0.7 and abs(partial_xcorr(c + 0.5 * x, c + 0.5 * y, [c], 0)) < 0.2
    assert partial_xcorr(c + x, c + x + 0.3 * y, [c], 0) > 0.9
    assert partial_xcorr(x[3:], x[:-3], [], 4) > 0.99  # the lag as in max_xcorr


def test_algorithm_1_own_voice_after_the_louder_face_is_regressed_out():
    """A false lip movement whose direction carries talker a's leakage (3 dB down, a few dB of its own level
    wobble) and whose mouth moves much like a's speech: its audio follows its mouth (0.8-0.9) about as well as
    a's audio does, so neither the exclusive nor the louder-face test rejects it. With a's audio regressed out
    (``own_voice_min``) little of that is left in most segments; the quiet talker b (its own speech, a's leakage
    on top) keeps its own voice, and a is untouched."""
    t_s, t_m, pw, mouths = _speech_pair()
    faces = {"a": -12.0, "m": 0.0, "b": 14.0}
    old_m = new_m = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        wobble = mouths[0] + 0.03 * rng.standard_normal(len(t_m))
        level_db = np.convolve(rng.standard_normal(len(t_s)), np.ones(15) / 15, mode="same") * 4.0
        power_a = pw[0] + 0.1 * pw[1]
        power = {"a": power_a, "m": 0.5 * power_a * 10.0 ** (level_db / 10.0), "b": 0.3 * pw[1] + 0.05 * pw[0]}
        mouth = {"a": mouths[0], "m": wobble, "b": mouths[1]}
        old = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(own_voice_min=None), faces)
        new = speaker_activity(t_s, power, t_m, mouth, ActivityConfig(), faces)
        assert ActivityConfig().own_voice_min == 0.4
        assert np.array_equal(old["a"].active, new["a"].active) and new["a"].active.all()
        assert np.array_equal(old["b"].active, new["b"].active) and new["b"].active.all()
        old_m += int(old["m"].active.sum())
        new_m += int(new["m"].active.sum())
    assert old_m >= 38, old_m  # of 40 segments: the old tests let it through
    assert new_m <= 10, new_m
