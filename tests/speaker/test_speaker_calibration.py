"""Open-set calibration by cross-validation over acquisitions (agents/acoustic/speaker/): the
impostor trials of a small database use the other speakers' full models, so those must be given."""

import numpy as np
import pytest

from agents.acoustic import speaker as spk

D = 6


def _speakers(n_speakers: int, rng: np.random.Generator) -> dict[str, list[spk.Utterance]]:
    """Five synthetic acquisitions of 120 frames per speaker (speaker s centred at 4 on axis s: no voice lies
    between two others)."""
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
        c = spk.calibrate(db, folds, cfg, models)
        g, i, thr = c.genuine, c.impostor, c.threshold
        assert g.size == i.size == len(c.trials) == n_speakers * 10    # 5 folds x 2 halves x speakers x 1 copy
        assert c.background is not None and len(c.fold_backgrounds) == 5
        if n_speakers >= min_speakers:     # the target false-reject rate of the genuine trials
            assert thr == pytest.approx(np.quantile(g, cfg.false_reject_target))
            assert np.max(i) < thr and 0.0 < np.mean(g < thr) <= cfg.false_reject_target, (np.max(i), thr)
        else:                              # equal-error point: here a quarter of the gap above the impostors
            assert np.max(i) < thr < np.min(g), (min_speakers, np.max(i), thr, np.min(g))
        assert c.copy_snr_db == c.copy_thresholds == []        # no SNR estimates: one threshold for all


def test_copy_thresholds_pool_the_genuine_tail_over_the_copies():
    """Genuine scores N(m_j, 1) in three copies of 2000 trials: each threshold is m_j + the 5 % point of
    N(0, 1), -1.645, within 0.1 (pooled tail); a copy without trials is an error, not a silent NaN."""
    rng = np.random.default_rng(11)
    offsets = np.array([-2.0, 0.5, 1.5])
    copy = np.repeat(np.arange(3), 2000)
    g = offsets[copy] + rng.standard_normal(copy.size)
    t = spk.copy_thresholds(g, copy, 3, 0.05)
    assert np.allclose(t, offsets - 1.645, atol=0.1), t
    assert abs(np.mean(g < np.array(t)[copy]) - 0.05) < 0.002      # the pooled quantile: 5 % of all trials
    t10 = spk.copy_thresholds(g, copy, 3, 0.10)
    assert np.all(np.array(t10) > np.array(t))                      # a higher target, a higher threshold
    with pytest.raises(ValueError, match="no genuine trial"):
        spk.copy_thresholds(g, copy, 4, 0.05)


def test_each_copy_gets_its_threshold_at_its_median_snr():
    """Two copies per acquisition, the second noisier (voices pulled toward the origin and spread): each
    copy's threshold sits at the target false-reject rate of the genuine trials, above its own impostor
    trials, at the median SNR of the copy."""
    rng = np.random.default_rng(5)
    db = {}
    for s in range(6):
        voice = np.zeros(D)
        voice[s] = 4.0
        db[f"s{s}"] = [spk.Utterance([voice + rng.normal(0.0, 1.0, (120, D)), 0.6 * voice + rng.normal(0.0, 1.6, (120, D))],
                                     [30.0 + a, 12.0 - a]) for a in range(5)]
    cfg = spk.ModelConfig(n_states=1, n_mix=2, n_iter=5, ubm_mix=4, augment_snr_db=[10.0])
    folds = {n: spk.fold_models(u, cfg) for n, u in db.items()}
    c = spk.calibrate(db, folds, cfg)
    assert c.copy_snr_db == [32.0, 10.0]
    copy = np.array([k for _, _, k in c.trials])
    assert c.copy_thresholds == pytest.approx(spk.copy_thresholds(c.genuine, copy, 2, cfg.false_reject_target))
    for j in (0, 1):
        assert np.max(c.impostor[copy == j]) < c.copy_thresholds[j] < np.median(c.genuine[copy == j])
    below = np.mean(c.genuine < np.array(c.copy_thresholds)[copy])
    assert 0.0 < below <= cfg.false_reject_target, below
    table = {"threshold": c.threshold, "copy_snr_db": c.copy_snr_db, "copy_thresholds": c.copy_thresholds}
    assert spk.threshold_at(table, 32.0) == pytest.approx(c.copy_thresholds[0])
    assert spk.threshold_at(table, 50.0) == pytest.approx(c.copy_thresholds[0])       # held beyond the ends
    assert spk.threshold_at(table, 0.0) == pytest.approx(c.copy_thresholds[1])
    assert spk.threshold_at(table, 21.0) == pytest.approx(np.mean(c.copy_thresholds))   # linear between
    assert spk.threshold_at(table, None) == spk.threshold_at(table, float("nan")) == c.threshold
    assert spk.threshold_at({"threshold": 1.5}, 20.0) == 1.5


def test_identification_averages_the_fold_systems():
    db = _speakers(3, np.random.default_rng(6))
    db["s2"] = db["s2"][:3]                     # fewer acquisitions than folds: its full model fills in
    cfg = spk.ModelConfig(n_states=1, n_mix=2, n_iter=3, ubm_mix=4, augment_snr_db=[])
    models = {n: spk.speaker_model(u, cfg) for n, u in db.items()}
    folds = {n: spk.fold_models(u, cfg) for n, u in db.items()}
    c = spk.calibrate(db, folds, cfg, models)
    systems = spk.fold_systems(models, folds, c.fold_backgrounds)
    assert len(systems) == 5 and systems[4][0]["s2"] is models["s2"] and systems[2][0]["s2"] is folds["s2"][2]
    X = db["s1"][0].copies[0]
    scores, ranking = spk.ensemble_scores(systems, X, 0.2)
    per = [spk.speaker_scores(m, u, X, 0.2) for m, u in systems]
    for n in models:
        assert scores[n] == pytest.approx(np.mean([p[0][n] for p in per]))
        assert ranking[n] == pytest.approx(np.mean([p[1][n] for p in per]))
    r = spk.identify_features(systems, 0.0, X, 0.2, snr_db=17.0)
    assert (r.best, r.snr_db, r.threshold) == ("s1", 17.0, 0.0) and r.ranking == pytest.approx(ranking)
    # the full models rank; the open-set score stays the fold systems' average
    r = spk.identify_features(systems, 0.0, X, 0.2, ranking_models=(models, c.background))
    assert r.ranking == pytest.approx(spk.speaker_scores(models, c.background, X, 0.2)[1])
    assert r.scores == pytest.approx(scores) and r.score == pytest.approx(scores[r.best])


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


@pytest.mark.parametrize("norm", ["z", "s"])
def test_gmm_ubm_threshold_holds_its_false_accept_target_on_strangers(norm):
    """The GMM-UBM threshold (agents/acoustic/speaker/room_db.py, calibrate): its impostor trials are cohort voices
    scored by a calibration half that has never seen them, as an intruder is to the full system; so the fraction
    of true strangers (voices in no UBM and no normalisation) that the full system accepts is near the target.

    Synthetic voices in 8-D: voice ``mu ~ N(0, I)``, frames ``N(mu + c, I)`` with a room offset ``c ~ N(0, 0.3^2 I)``
    per copy (none on the clean one); 40 cohort voices, 3 enrolled speakers (4 acquisitions + 3 copies each), 400
    strangers. Target 5 %: the calibration sees 2 x 60 impostor trials, the strangers' rate has a binomial sd of
    1.1 %."""
    from agents.acoustic.speaker import cohort as cohort_mod
    from agents.acoustic.speaker import ubm as U
    from agents.acoustic.speaker.room_db import calibrate

    rng = np.random.default_rng(21)
    dim, frames = 8, 150

    def signals(mu, n_copies):
        return [mu + rng.standard_normal((frames, dim)) + (rng.normal(0.0, 0.3, dim) if k else 0.0)
                for k in range(n_copies + 1)]
    feats, spk, clean = [], [], []
    for j in range(40):
        xs = signals(rng.standard_normal(dim), 3)
        feats += xs
        spk += [j] * len(xs)
        clean += [k == 0 for k in range(len(xs))]
    c = cohort_mod.from_features(feats, np.array(spk), np.array(clean), [f"v{j:02d}" for j in range(40)], 16)
    assert [h.N.shape for h in c.halves] == [c.N.shape] * 2
    ubms = [c.ubm] + [h.ubm for h in c.halves]
    st, hst = {}, {}
    voices = {f"e{k}": rng.standard_normal(dim) for k in range(3)}
    for name, mu in voices.items():
        acq = [signals(mu, 3) for _ in range(4)]
        per = []
        for ubm in ubms:
            s = [[U.bw_stats(ubm, X) for X in a] for a in acq]
            per.append((np.array([[v[0] for v in a] for a in s]), np.array([[v[1] for v in a] for a in s])))
        st[name], hst[name] = per[0], per[1:]
    cal = calibrate(c, st, hst, 0.05, norm)
    assert cal["impostor"].size == 2 * 20 * 3 and cal["genuine"].size == 3 * 4 * 3
    assert cal["threshold"] == pytest.approx(np.quantile(cal["impostor"], 0.95))
    # with a false-reject target too (the default of RoomSpeakerDB): the balance of both on the same trials
    from agents.acoustic.speaker.decision import balanced_threshold
    cal2 = calibrate(c, st, hst, 0.10, norm, false_reject_target=0.05)
    assert np.array_equal(cal2["genuine"], cal["genuine"]) and np.array_equal(cal2["impostor"], cal["impostor"])
    assert cal2["threshold"] == pytest.approx(balanced_threshold(cal["genuine"], cal["impostor"], 0.05, 0.10))
    assert cal2["false_reject"] == pytest.approx(float(np.mean(cal["genuine"] < cal2["threshold"])))
    # the full system, as RoomSpeakerDB.identify scores (score_norm z or s)
    names = sorted(st)
    off = np.stack([U.map_offsets(st[n][0].sum(axis=(0, 1)), st[n][1].sum(axis=(0, 1)), c.relevance) for n in names])
    rev = ~c.clean
    z = U.linear_scores(c.ubm, off, c.N[rev], c.F[rev])

    def best_scores(Xs):
        N, F = (np.array(v) for v in zip(*[U.bw_stats(c.ubm, X) for X in Xs], strict=True))
        return U.normalise(norm, U.linear_scores(c.ubm, off, N, F), z,
                           U.linear_scores(c.ubm, c.model_offsets(), N, F).T)
    strangers = [signals(rng.standard_normal(dim), 1)[1] for _ in range(400)]
    accepted = float(np.mean(best_scores(strangers).max(axis=0) >= cal["threshold"]))
    assert 0.01 <= accepted <= 0.09, accepted
    genuine = best_scores([signals(voices[n], 1)[1] for n in names for _ in range(100)])
    true = np.repeat(np.arange(3), 100)
    assert np.mean(genuine.argmax(axis=0) == true) > 0.95
    rejected = float(np.mean(genuine[true, np.arange(true.size)] < cal["threshold"]))
    assert abs(rejected - cal["false_reject"]) < 0.1, (rejected, cal["false_reject"])


def test_balanced_threshold_is_the_minimax_of_the_two_error_rates_in_units_of_their_targets():
    """decision.balanced_threshold: genuine N(4, 1.5^2), impostor N(2, 0.7^2) (seeded). The returned threshold
    has the least cost max(FR / fr_target, FA / fa_target) of every threshold on a fine grid (to one trial's
    step); a looser false-accept target moves it down (fewer genuine rejected), equal targets give the
    equal-error point."""
    from agents.acoustic.speaker.decision import balanced_threshold, eer
    rng = np.random.default_rng(5)
    g, i = rng.normal(4.0, 1.5, 400), rng.normal(2.0, 0.7, 300)

    def cost(t, fr, fa):
        return max(np.mean(g < t) / fr, np.mean(i >= t) / fa)
    for fr, fa in ((0.05, 0.05), (0.05, 0.1), (0.1, 0.05)):
        t = balanced_threshold(g, i, fr, fa)
        best = min(cost(u, fr, fa) for u in np.linspace(0.0, 6.0, 6001))
        assert cost(t, fr, fa) <= best + 1e-12, (fr, fa, cost(t, fr, fa), best)
    assert balanced_threshold(g, i, 0.05, 0.2) < balanced_threshold(g, i, 0.05, 0.05) < balanced_threshold(g, i, 0.05, 0.01)
    e, te = eer(g, i)
    t = balanced_threshold(g, i, 0.05, 0.05)
    assert abs(np.mean(g < t) - np.mean(i >= t)) < 0.01 and abs(t - te) < 0.1, (t, te)
    with pytest.raises(ValueError):
        balanced_threshold(g, np.zeros(0), 0.05, 0.05)
