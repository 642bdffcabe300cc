"""Enrollment trains the speaker HMMs in a pool of spawned processes: the database must not depend on the
number of workers, and progress is reported up to the number of models trained."""

import numpy as np

from agents.acoustic import speaker as spk
from agents.acoustic.speaker.database import SpeakerDB
from tests.speaker import _scenes as S
from tests.speaker.conftest import ENROLLED, enrollment_signals


def test_models_and_threshold_do_not_depend_on_the_number_of_workers(tmp_path):
    assert S.have_espeak(), "espeak-ng is not installed (Debian package espeak-ng)"
    cfg = spk.ModelConfig(n_mix=2, n_iter=3, augment_snr_db=[10.0])      # small: the pool is under test
    speakers = {v.name: (enrollment_signals(v), None) for v in ENROLLED[:2]}
    dbs, calls = {}, {}
    for workers in (1, 2):
        calls[workers] = []
        db = SpeakerDB(tmp_path / f"w{workers}", model_cfg=cfg, workers=workers,
                       progress=lambda d, t, what, c=calls[workers]: c.append((d, t, what)))
        db.enroll_many(speakers)
        dbs[workers] = SpeakerDB(tmp_path / f"w{workers}").load()
    # 2 speakers x (1 full + 5 fold models), then the 5 calibration folds; progress from 0 to the total, in order
    for workers, c in calls.items():
        models = [(d, t) for d, t, what in c if what == "training speaker models"]
        assert [d for d, _ in models] == list(range(13)) and {t for _, t in models} == {12}, (workers, c)
        assert [(d, t) for d, t, what in c if what == "calibration folds"] == [(f, 5) for f in range(1, 6)], c
        assert len(models) + 5 == len(c), c
    a, b = dbs[1], dbs[2]
    assert a.threshold == b.threshold and a.meta["calibration"] == b.meta["calibration"]
    for name in a.names():
        for arr in ("startprob_", "transmat_", "weights_", "means_", "covars_"):
            np.testing.assert_array_equal(getattr(a.models[name], arr), getattr(b.models[name], arr), err_msg=name)
    x = S.utterance(ENROLLED[0], [12], 3.0)
    assert a.identify(x, S.FS_HZ).scores == b.identify(x, S.FS_HZ).scores
