"""Open-set calibration by cross-validation over half-acquisitions (agents/acoustic/speaker.py): the
impostor trials of a small database use the other speakers' full models, so those must be given."""

import numpy as np

from agents.acoustic import speaker as spk

D = 3


def _speakers(n_speakers: int, rng: np.random.Generator) -> dict[str, list[spk.Utterance]]:
    """Five synthetic acquisitions of 120 frames per speaker (speaker s centred at 3 s on axis 0)."""
    out = {}
    for s in range(n_speakers):
        voice = np.zeros(D)
        voice[0] = 3.0 * s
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
    db = _speakers(3, np.random.default_rng(2))
    for min_speakers in (2, 6):                  # text-independent and text-dependent impostor trials
        cfg = spk.ModelConfig(n_states=1, n_mix=2, n_iter=5, ubm_mix=4, augment_snr_db=[],
                              text_independent_min_speakers=min_speakers)
        models = {n: spk.speaker_model(u, cfg) for n, u in db.items()}
        folds = {n: spk.fold_models(u, cfg) for n, u in db.items()}
        g, i, thr, ubm = spk.calibrate(db, folds, cfg, models)
        assert g.size == i.size == 3 * 10 and ubm is not None        # 10 folds x 3 speakers x 1 copy
        assert np.max(i) < thr < np.min(g), (min_speakers, np.max(i), thr, np.min(g))
