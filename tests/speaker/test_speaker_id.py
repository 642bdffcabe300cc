"""Speaker identification on synthetic espeak-ng voices (002 sec. 4.3): enroll three, identify held-out
utterances, reject an unenrolled voice. Full open-set and noise numbers: tests/benchmarks/bench_speaker.py."""

import numpy as np
import pytest

from agents.acoustic import speaker as spk
from agents.acoustic.speaker.database import SpeakerDB
from tests.speaker import _scenes as S
from tests.speaker.conftest import ENROLLED, FS, held_out

UNENROLLED = [S.VOICES[9], S.UNKNOWN_EXTRA[1], S.UNKNOWN_EXTRA[5]]   # judy, nina, rupert: distinct voices
# (near-duplicate unknown voices are measured, not asserted, in tests/benchmarks/bench_speaker.py)


@pytest.mark.parametrize("voice", ENROLLED, ids=lambda v: v.name)
def test_held_out_utterances_identified(enrolled_db, voice):
    db = SpeakerDB(enrolled_db).load()
    for text_id in (10, 13, 16):
        r = db.identify(held_out(voice, text_id), FS)
        assert r.best == voice.name, (text_id, r.scores)
        assert r.name == voice.name, (text_id, r.score, r.threshold)


@pytest.mark.parametrize("voice", UNENROLLED, ids=lambda v: v.name)
def test_unenrolled_voice_is_unknown(enrolled_db, voice):
    db = SpeakerDB(enrolled_db).load()
    for text_id in (10, 13):
        r = db.identify(held_out(voice, text_id), FS)
        assert r.name == spk.UNKNOWN, (text_id, r.best, r.score, r.threshold)


def test_identification_survives_noise_at_10db(enrolled_db):
    db = SpeakerDB(enrolled_db).load()
    rng = np.random.default_rng(5)
    for v in ENROLLED:
        x = held_out(v, 12)
        x = x + rng.standard_normal(x.size) * np.sqrt(S.active_power(x) / 10.0)
        assert db.identify(x, FS).best == v.name


def test_sample_rate_is_resampled(enrolled_db):
    """A 22.05 kHz file of an enrolled voice gives the same answer as its 16 kHz version."""
    from scipy.signal import resample_poly
    db = SpeakerDB(enrolled_db).load()
    x = held_out(ENROLLED[1], 11)
    r16 = db.identify(x, FS)
    r22 = db.identify(resample_poly(x, 441, 320), 22050)
    assert r22.name == r16.name == ENROLLED[1].name
    assert abs(r22.score - r16.score) < 0.3


def test_metadata_and_calibration(enrolled_db):
    db = SpeakerDB(enrolled_db).load()
    assert db.names() == sorted(v.name for v in ENROLLED)
    for v in ENROLLED:
        m = db.meta["speakers"][v.name]
        assert m["n_utterances"] == 5 and m["n_frames"] > 500 and m["n_folds"] == 5   # one fold per acquisition
        folds = db._load_folds(v.name)
        full = db.models[v.name].means_.shape          # (states, mixtures, dims); a fold model has fewer frames
        assert len(folds) == 5 and all(f.means_.shape[::2] == full[::2] and f.means_.shape[1] <= full[1] for f in folds)
        assert m["enrolled_utc"].endswith("+00:00")
    cal = db.meta["calibration"]
    n_copies = 1 + len(db.model_cfg.augment_snr_db)
    assert len(cal["genuine"]) == len(cal["impostor"]) == 30 * n_copies    # 5 folds x 2 halves x 3 speakers x copies
    trials = cal["trials"]                  # (fold, speaker, copy) of each trial, in score order
    assert len(trials) == len(cal["genuine"])
    assert sorted({f for f, _, _ in trials}) == list(range(5)) and sorted({c for *_, c in trials}) == list(range(n_copies))
    assert all(sum(t == [f, v.name, c] for t in trials) == 2 for f in range(5) for v in ENROLLED for c in range(n_copies))
    # the threshold is the equal-error point of the calibration trials (inside the gap if they separate)
    g, i = np.array(cal["genuine"]), np.array(cal["impostor"])
    assert np.mean(g < db.threshold) == pytest.approx(np.mean(i >= db.threshold), abs=0.03)
    assert np.isfinite(db.threshold)
    assert db.meta["features"]["n_mfcc"] == 20 and db.meta["model"]["n_states"] >= 1
    assert "text-dependent" in cal["method"]       # 3 speakers < text_independent_min_speakers
    # below text_independent_min_speakers one threshold for every SNR, and identification says so
    assert cal["copy_snr_db"] == cal["copy_thresholds"] == [] and db.threshold_at(20.0) == db.threshold
    # the SNR estimate of every enrollment copy is stored with the features: clean first, then noisier
    utts = db._load_features("alice")
    assert all(len(u.snr_db) == n_copies and np.all(np.diff(u.snr_db) < 0) for u in utts)
    # identification averages the five fold systems, each with its own stored background
    assert len(db.fold_backgrounds) == len(db.systems) == 5 and all(b is not None for b in db.fold_backgrounds)
    r = db.identify(held_out(ENROLLED[0], 11), FS)
    assert r.threshold == db.threshold and r.snr_db is not None and np.isfinite(r.snr_db)


def test_saved_models_score_like_fresh_ones(enrolled_db):
    """Models reloaded from the npz files reproduce hmmlearn's scores of a model trained in memory."""
    db = SpeakerDB(enrolled_db).load()
    utts = db._load_features("bob")
    fresh = spk.speaker_model(utts, db.model_cfg)
    X = utts[0].copies[0]
    # the stored features are float32 (the models were trained on float64): 1e-5 nats/frame of slack
    assert abs(spk.frame_loglik(fresh, X) - spk.frame_loglik(db.models["bob"], X)) < 1e-5


def test_remove_and_reenroll(db_copy):
    db = SpeakerDB(db_copy)
    db.remove("carol")
    db = SpeakerDB(db_copy).load()
    assert db.names() == ["alice", "bob"]
    r = db.identify(held_out(ENROLLED[2], 10), FS)
    assert r.best != "carol" and "carol" not in r.scores
    assert not (db_copy / "models" / "carol.npz").exists()
    assert not (db_copy / "folds" / "carol.npz").exists() and (db_copy / "folds" / "bob.npz").exists()


def test_enroll_rejects_bad_input(tmp_path):
    db = SpeakerDB(tmp_path / "db")
    x = held_out(ENROLLED[0], 10)
    with pytest.raises(ValueError, match="at least 3 utterances"):
        db.enroll("alice", [(x, FS)])
    with pytest.raises(ValueError, match="name"):
        db.enroll("unknown", [(x, FS)] * 5)
    with pytest.raises(ValueError, match="#2.*speech frames"):
        db.enroll("alice", [(x, FS), (x, FS), (np.zeros(FS), FS), (x, FS), (x, FS)])


def test_decision_rule_and_eer():
    r = spk.decide({"a": 1.0, "b": 2.0}, threshold=1.5)
    assert (r.name, r.best) == ("b", "b")
    r = spk.decide({"a": 1.0, "b": 1.2}, threshold=1.5)
    assert (r.name, r.best) == ("unknown", "b")
    e, t = spk.eer(np.array([1.0, 2.0, 3.0, 4.0]), np.array([-1.0, 0.0, 1.5, 5.0]))
    assert e == pytest.approx(0.25) and 1.0 < t <= 2.0
    assert spk.choose_threshold(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == pytest.approx(1.25)   # 1/4 of the gap
    assert spk.choose_threshold(np.array([1.0, 3.0, 4.0]), np.array([0.0, 2.0, 5.0])) == pytest.approx(
        spk.eer(np.array([1.0, 3.0, 4.0]), np.array([0.0, 2.0, 5.0]))[1])                            # overlap: EER
    assert spk.choose_threshold(np.array([2.0, 3.0]), np.array([])) == pytest.approx(1.5)


def test_speaker_stream_identifies_sliding_windows(enrolled_db):
    db = SpeakerDB(enrolled_db).load()
    stream = spk.SpeakerStream(db.identify, FS, window_s=3.0, hop_s=1.0)
    x = S.utterance(ENROLLED[0], [14, 15], 5.0)
    results = [stream.push(x[i:i + 1600]) for i in range(0, x.size, 1600)]
    got = [r for r in results if r is not None]
    assert len(got) >= 2
    assert all(r.best == "alice" for r in got)
    assert stream.push(np.zeros(3 * FS)) is None      # silence: no decision, no crash
