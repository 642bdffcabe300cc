"""TrackAudio: beams toward fused Track messages -> AudioChunks, speaker labels, labelled measurements.

Scene: a 16-mic circular array (pyroomacoustics geometry, anechoic: the test database is enrolled on dry
speech), a synthetic espeak-ng talker at a known position, 1 s of sensor noise before the speech.
Truth: the simulated geometry, the dry signal and the enrolled/unenrolled identity of the talker.
"""

import math

import numpy as np
import pytest

from agents.acoustic.array import ArrayConfig, mic_positions_site
from agents.acoustic.speaker import UNKNOWN
from agents.acoustic.speaker.database import SpeakerDB
from agents.acoustic.beamforming.track_audio import TrackAudio, TrackAudioConfig, gate_distance
from common.messages import AudioChunk, Detection, Measurement, Pose2D, Track
from tests.speaker import _scenes as S
from tests.speaker.conftest import ENROLLED, FS, enrolled_db  # noqa: F401  (session fixture)

T0 = 1.7e9 + 0.25          # UNIX capture time of the first sample
TGT = (4.4, 3.4)
ARRAY = ArrayConfig(array_id="arr", n_mics=16, diameter_m=0.30, sample_rate_hz=FS,
                    x_m=S.ARRAY_CENTER_M[0], y_m=S.ARRAY_CENTER_M[1], heading_rad=0.0)
BLOCK = 1024


def _scene(voice, text_id, seed):
    mic = mic_positions_site(ARRAY)
    (h,) = S.rirs(mic, [TGT], None)
    lead = FS
    speech = S.utterance(voice, [text_id], 4.0)[: 4 * FS]
    s = np.concatenate([np.zeros(lead), speech])
    x = S.convolve(h, s, s.size)
    rng = np.random.default_rng(seed)
    x = x + S.sensor_noise(x.shape, S.active_power(x[0]) * 10 ** (-25 / 10), rng)
    return x, lead


def _track(tid=7, status="confirmed", entity=None, t=T0 + 1.0, xy=TGT):
    return Track(id=tid, t=t, x=np.array([xy[0], xy[1], 0.0, 0.0]), P=np.diag([0.05, 0.05, 0.01, 0.01]),
                 status=status, sources=["cam1"], attrs={}, entity=entity)


def _run(ta, x, lead):
    results = []
    for i in range(0, x.shape[1], BLOCK):
        results += ta.process(x[:, i:i + BLOCK], T0 + i / FS)
    return results


def test_mic_geometry_matches_scene():
    assert np.allclose(mic_positions_site(ARRAY), S.circular_array(16, 0.15), atol=1e-9)


def test_chunks_and_enrolled_speaker(enrolled_db):  # noqa: F811
    db = SpeakerDB(enrolled_db).load()
    voice = ENROLLED[1]
    x, lead = _scene(voice, 12, seed=3)
    ta = TrackAudio(ARRAY, "arr", TrackAudioConfig(), identify=db.identify)
    ta.update_track(_track())
    ta.update_track(_track(tid=8, status="tentative", xy=(1.0, 1.0)))      # not beamed
    ta.update_track(_track(tid=9, entity="robot", xy=(1.0, 4.0)))          # known entity: not beamed
    res = _run(ta, x, lead)
    assert {r.track_id for r in res} == {7}
    chunks = [r.chunk for r in res if r.chunk is not None]
    assert all(isinstance(c, AudioChunk) and c.track_id == 7 and c.rate_hz == FS and c.agent == "arr"
               for c in chunks)
    # contiguous timestamps starting at the capture time of the first input sample
    assert chunks[0].t == pytest.approx(T0, abs=1e-9)
    n = np.array([len(c.pcm) // 2 for c in chunks])
    t = np.array([c.t for c in chunks])
    assert np.allclose(np.diff(t), n[:-1] / FS, atol=1e-6)
    # the stream lags by n_fft - hop plus < 1 hop: everything but the tail came out
    assert 1536 <= x.shape[1] - n.sum() < 2048
    # the PCM at time t is the signal at time t: aligned with the reference mic (distortionless at mic 0)
    y = np.concatenate([np.frombuffer(c.pcm, dtype="<i2") for c in chunks]).astype(float) / 32767.0
    ref = x[0, : y.size]
    seg = slice(lead, y.size)
    lags = np.arange(-40, 41)
    xc = [np.dot(y[seg], np.roll(ref, k)[seg]) for k in lags]
    assert lags[int(np.argmax(xc))] == 0
    g = np.dot(y[seg], ref[seg]) / np.dot(ref[seg], ref[seg])
    assert 0.8 < g < 1.2                 # unit gain toward the track (int16 at full scale 1.0)
    # identification on the beam
    ids = [r for r in res if r.new_identification]
    assert ids, "no identification window completed"
    assert ids[-1].speaker == voice.name, (ids[-1].identification.best, ids[-1].identification.score)
    assert ids[-1].speaker_score > 0.5
    assert chunks[-1].attrs["speaker"] == voice.name

    # measurements: a bearing toward the track gets the label, one elsewhere does not
    th = math.atan2(TGT[1] - ARRAY.y_m, TGT[0] - ARRAY.x_m)
    sensor = Pose2D(ARRAY.x_m, ARRAY.y_m, 0.0)
    dets = [Detection("bearing", np.array([th + 0.02]), np.array([[0.03 ** 2]]), {}),
            Detection("bearing", np.array([th + 2.0]), np.array([[0.03 ** 2]]), {}),
            Detection("position", np.array([TGT[0] + 0.1, TGT[1]]), np.eye(2) * 0.04, {}),
            Detection("position", np.array([TGT[0] + 0.1, TGT[1]]), np.eye(2) * 0.04, {}, entity="robot")]
    m = Measurement(agent="arr", seq=1, t=T0 + 5.0, sensor=sensor, detections=dets)
    assert ta.attach(m) == 2
    assert dets[0].attrs["speaker"] == voice.name and 0.5 < dets[0].attrs["speaker_score"] < 1.0
    assert dets[2].attrs["speaker"] == voice.name
    assert "speaker" not in dets[1].attrs and "speaker" not in dets[3].attrs
    ta.close()


def test_unenrolled_voice_is_unknown(enrolled_db):  # noqa: F811
    db = SpeakerDB(enrolled_db).load()
    x, lead = _scene(S.VOICES[9], 13, seed=4)          # judy: not enrolled
    ta = TrackAudio(ARRAY, "arr", TrackAudioConfig(), identify=db.identify)
    ta.update_track(_track(tid=3))
    res = _run(ta, x, lead)
    ids = [r for r in res if r.new_identification]
    assert ids and all(r.speaker == UNKNOWN for r in ids), [(r.identification.best, r.identification.score)
                                                            for r in ids]


def test_no_db_beams_only_and_wav(tmp_path):
    x, lead = _scene(ENROLLED[0], 14, seed=5)
    x = x[:, : 2 * FS]
    ta = TrackAudio(ARRAY, "arr", TrackAudioConfig(wav_dir=str(tmp_path)), identify=None)
    ta.update_track(_track(tid=4))
    res = _run(ta, x, lead)
    assert res and all(r.identification is None and r.speaker is None for r in res)
    ta.close()
    import soundfile as sf

    w, fs = sf.read(tmp_path / "arr_track4.wav")
    n = sum(len(r.chunk.pcm) // 2 for r in res if r.chunk is not None)
    assert fs == FS and w.size == n
    # deleted track: the beam goes away
    ta = TrackAudio(ARRAY, "arr", TrackAudioConfig(), identify=None)
    ta.update_track(_track(tid=4))
    assert ta.process(x[:, :BLOCK], T0)
    ta.update_track(_track(tid=4, status="deleted"))
    assert ta.process(x[:, BLOCK:2 * BLOCK], T0 + BLOCK / FS) == []


def test_gate_distance_bearing_matches_position_geometry():
    """Bearing gate: a bearing error equal to the track's angular std gives d2 ~ 1 (1-D chi-square)."""
    tr = _track(xy=(5.0, 2.5))               # 2 m east of the array centre
    sensor = Pose2D(3.0, 2.5, 0.0)
    sig_th = math.sqrt(0.05) / 2.0           # lateral std 0.224 m at 2 m
    det = Detection("bearing", np.array([sig_th]), np.array([[1e-12]]), {})
    assert gate_distance(det, sensor, tr, tr.t, 2.0) == pytest.approx(1.0, rel=1e-3)
    # heading: the same site-frame bearing expressed in a rotated sensor frame
    det2 = Detection("bearing", np.array([sig_th - 0.5]), np.array([[1e-12]]), {})
    assert gate_distance(det2, Pose2D(3.0, 2.5, 0.5), tr, tr.t, 2.0) == pytest.approx(1.0, rel=1e-3)


def test_agent_beams_toward_track_on_the_bus(router, tmp_path, enrolled_db):  # noqa: F811
    """The agent process (file source, real bus): a Track from the bus -> AudioChunks on the audio key
    and measurements labelled with the enrolled talker."""
    import subprocess
    import threading
    import time

    import soundfile as sf
    import yaml

    from agents.sim.acoustics import BlockRenderer, Emission, spl_to_pa
    from common import codec
    from tests.conftest import spawn, stop
    from tests.spine._bus import Collector, bus_session

    arr = ArrayConfig(array_id="ac1", x_m=1.0, y_m=2.0, heading_rad=0.3)
    mics = np.c_[mic_positions_site(arr), np.full(32, arr.height_m)]
    src = np.array([3.0, 3.5])
    voice = ENROLLED[1]
    speech = S.utterance(voice, [12], 5.0)[: 5 * FS]
    sig = np.concatenate([np.zeros(FS), speech / S.active_power(speech) ** 0.5 * spl_to_pa(65)]).astype(np.float32)
    r = BlockRenderer(mics, FS, [Emission("s", "speech", 0.0, sig, lambda t: src, 1.5, static=True)],
                      None, noise_spl_db=30.0, seed=1)
    x = np.concatenate([r.render(1024) for _ in range(len(sig) // 1024)], axis=1)
    sf.write(str(tmp_path / "a.wav"), x.T, FS, subtype="FLOAT")
    t0 = time.time()
    cfg = {"agent_id": "ac1", "site": "test", "bus": router.bus(), "status_period_s": 0.5,
           "source": {"type": "file", "path": str(tmp_path / "a.wav"), "t0_unix": t0, "realtime": True},
           "array": arr.model_dump(exclude_none=True), "localizer": {"source_height_m": 1.5},
           "speaker_db": str(enrolled_db), "track_audio": {"source_height_m": 1.5}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    sess = bus_session(router)
    meas = Collector(sess, "dps/test/meas/ac1")
    audio = Collector(sess, "dps/test/audio/ac1")
    pub = sess.declare_publisher("dps/test/tracks")
    done = threading.Event()
    trk = Track(id=5, t=t0 + 1.0, x=np.array([src[0], src[1], 0.0, 0.0]), P=np.diag([0.1, 0.1, 0.01, 0.01]),
                status="confirmed", sources=["cam1"], attrs={})

    def feed():
        while not done.wait(0.2):
            pub.put(codec.encode(trk))

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    proc = spawn(["-m", "agents.acoustic.main", "--config", str(tmp_path / "c.yaml")], stdout=subprocess.DEVNULL)
    try:
        assert proc.wait(60) == 0
        time.sleep(0.3)
    finally:
        done.set()
        stop(proc)
        th.join(2)
        sess.close()
    chunks = [c for c in audio.messages() if isinstance(c, AudioChunk)]
    assert chunks, "no AudioChunk on the audio key"
    assert all(c.track_id == 5 and c.rate_hz == FS and c.agent == "ac1" for c in chunks)
    assert all(t0 - 1e-6 <= c.t <= t0 + x.shape[1] / FS for c in chunks)
    assert any(c.attrs.get("speaker") == voice.name for c in chunks), [c.attrs.get("speaker") for c in chunks]
    ms = [m for m in meas.messages() if isinstance(m, Measurement)]
    labelled = [d.attrs for m in ms for d in m.detections if "speaker" in d.attrs]
    assert labelled and all(a["speaker"] == voice.name for a in labelled), labelled


def test_fusion_keeps_the_label_of_labelled_bearings():
    """Contract with fusion_server: bearings carrying speaker/speaker_score (0..1) on a camera track give
    the track the label and one 'identified' event (TrackerConfig.identify_score 0.8)."""
    from fusion_server.fuser import Fuser

    f, events = Fuser(), []
    tgt = np.array([3.0, 3.5])
    th = math.atan2(tgt[1] - 2.0, tgt[0] - 1.0)
    for k in range(30):
        t = 10.0 + 0.1 * k
        events += f.ingest(Measurement(agent="cam1", seq=k, t=t, sensor=Pose2D(0, 0, 0),
                                       detections=[Detection("position", tgt.copy(), np.eye(2) * 0.01, {})])).events
        if k > 10:
            d = Detection("bearing", np.array([th]), np.array([[1e-4]]), {"speaker": "bob", "speaker_score": 0.97})
            events += f.ingest(Measurement(agent="ac1", seq=k, t=t + 0.05, sensor=Pose2D(1.0, 2.0, 0.0),
                                           detections=[d])).events
    (tr,) = f.track_messages()
    assert tr.attrs["speaker"] == "bob" and tr.attrs["speaker_score"] == pytest.approx(0.97)
    assert [e.kind for e in events].count("identified") == 1


def test_missing_speaker_db_is_a_clear_config_error(tmp_path):
    from types import SimpleNamespace

    from agents.acoustic.beamforming.track_audio import open_track_audio

    cfg = SimpleNamespace(agent_id="arr", beamform=True, speaker_db=str(tmp_path / "nope"), track_audio=None)
    with pytest.raises(ValueError, match="speaker_db: .*no speaker database"):
        open_track_audio(cfg, ARRAY)
    assert open_track_audio(SimpleNamespace(agent_id="arr", beamform=False), ARRAY) is None
    ta = open_track_audio(SimpleNamespace(agent_id="arr", beamform=True, speaker_db=None, track_audio=None), ARRAY)
    assert ta is not None and ta.identify is None
