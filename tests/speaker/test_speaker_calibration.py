"""Open-set calibration by cross-validation over acquisitions (agents/acoustic/speaker.py): the
impostor trials of a small database use the other speakers' full models, so those must be given."""

import numpy as np
import pytest

from agents.acoustic import speaker as spk

D = 6


def _speakers(n_speakers: int, rng: np.random.Generator) -> dict[str, list[spk.Utterance]]:
    """Five synthetic acquisitions of 120 frames per speaker (speaker s centred at 4 on axis s: no voice lies
    between two others, where a background trained without it would score it like a mixture of them)."""
    out = {}
    for s in range(n_speakers):
        voice = np.zeros(D)
        voice[s] = 4.0
        out[f"s{s}"] = [spk.Utterance([voice + rng.normal(0.0, 1.0, (120, D))]) for _ in range(5)]
    return out


def test_calibrate_needs_full_models_below_the_text_independent_size():
    db = _speakers(2, np.random.default_rng(1))
    cfg = spk.ModelConfig(n_states=1, n_mix=2, n_iter=3, ubm_mix=4, augment_snr_db=[],
                          text_independent_min_speakers=6)
    folds = {n: spk.fold_models(u, cfg) for n, u in db.items()}
    try:
        spk.calibrate(db, folds, cfg)
    except ValueError as e:
        assert "full speaker models" in str(e)
    else:
        raise AssertionError("calibrate without full models below text_independent_min_speakers did not fail")


def test_separated_voices_calibrate_between_genuine_and_impostor_trials():
    for n_speakers, min_speakers in ((6, 6), (3, 6)):   # text-independent and text-dependent impostor trials
        db = _speakers(n_speakers, np.random.default_rng(2))
        cfg = spk.ModelConfig(n_states=1, n_mix=2, n_iter=5, ubm_mix=4, augment_snr_db=[],
                              text_independent_min_speakers=min_speakers)
        models = {n: spk.speaker_model(u, cfg) for n, u in db.items()}
        folds = {n: spk.fold_models(u, cfg) for n, u in db.items()}
        g, i, thr, ubm = spk.calibrate(db, folds, cfg, models)
        assert g.size == i.size == n_speakers * 10 and ubm is not None     # 5 folds x 2 halves x speakers x 1 copy
        assert np.max(i) < thr < np.min(g), (min_speakers, np.max(i), thr, np.min(g))


def test_a_fold_holds_out_one_whole_acquisition_in_two_halves():
    rng = np.random.default_rng(3)
    utts = [spk.Utterance([rng.normal(size=(40 + k, D)), rng.normal(size=(40 + k, D))]) for k in range(4)]
    for f in range(4):
        train, held = spk.fold_split(utts, f)
        assert [k for k, u in enumerate(utts) if not any(u is t for t in train)] == [f] and len(train) == 3
        # clean copy first half, second half, then the noisy copy's halves: together the whole acquisition
        assert len(held) == 4
        for j, c in enumerate(utts[f].copies):
            assert np.array_equal(np.vstack(held[2 * j: 2 * j + 2]), c)
            assert held[2 * j].shape[0] == c.shape[0] // 2
    train, held = spk.fold_split(utts, 4)             # no fifth acquisition: nothing held out
    assert held is None and all(a is b for a, b in zip(train, utts, strict=True))
    assert spk.n_folds({"a": utts, "b": utts[:3]}) == 4


def test_frame_shares_sum_to_hmmlearn_loglik_and_the_ranking_drops_the_masked_frames():
    rng = np.random.default_rng(4)
    db = _speakers(2, rng)
    cfg = spk.ModelConfig(n_states=3, n_mix=2, n_iter=4, ubm_mix=4, augment_snr_db=[])
    m = spk.speaker_model(db["s0"], cfg)
    ubm = spk.background_model(list(db.values()), cfg)
    X = db["s0"][0].copies[0]
    for model in (m, ubm):
        shares = spk.frame_logliks(model, X)
        assert shares.shape == (X.shape[0],)
        assert shares.sum() == pytest.approx(model.score(X), rel=1e-9, abs=1e-6)
    # the plain score is the per-frame llr; masking 15 % of the frames with another voice pulls the plain
    # score down, while trimming the lowest 20 % of the frames keeps it near the clean one
    plain = spk.open_set_scores({"s0": m}, ubm, X)["s0"]
    assert plain == pytest.approx(spk.frame_loglik(m, X) - spk.frame_loglik(ubm, X), abs=1e-9)
    scores, ranking = spk.speaker_scores({"s0": m}, ubm, X, 0.2)
    assert scores["s0"] == pytest.approx(plain, abs=1e-6) and ranking["s0"] > plain   # open-set score: all frames
    masked = X.copy()
    masked[::7] = db["s1"][0].copies[0][::7][: masked[::7].shape[0]]
    drop_plain = plain - spk.open_set_scores({"s0": m}, ubm, masked)["s0"]
    drop_trim = ranking["s0"] - spk.speaker_scores({"s0": m}, ubm, masked, 0.2)[1]["s0"]
    assert drop_plain > 0.3 and drop_trim < 0.25 * drop_plain, (drop_plain, drop_trim)
    assert spk.trimmed_mean(np.array([5.0, 1.0, 3.0, 2.0, 4.0]), 0.4) == pytest.approx(4.0)
    assert spk.trimmed_mean(np.array([1.0]), 0.9) == 1.0


def test_the_ranking_picks_the_speaker_and_the_open_set_score_decides_unknown():
    r = spk.decide({"a": 1.0, "b": 0.5}, 0.8, 10, ranking={"a": 1.2, "b": 1.5})
    assert (r.best, r.name, r.score) == ("b", "unknown", 0.5)      # b ranks first; its open-set score 0.5 < 0.8
    r = spk.decide({"a": 1.0, "b": 0.9}, 0.8, 10, ranking={"a": 1.2, "b": 1.5})
    assert (r.best, r.name, r.score, r.ranking["b"]) == ("b", "b", 0.9, 1.5)
    assert spk.decide({"a": 1.0, "b": 0.9}, 0.8).best == "a"        # without a ranking: the open-set scores
