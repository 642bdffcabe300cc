"""The d-vector backend (GMM-UBM fused with Resemblyzer d-vectors, issue 21) on real read speech.

Same clips as tests/speaker/test_real_speech.py (tests/data/realspeech/, README there): two enrolled speakers with the
shipped cohort and its d-vectors (57 LibriSpeech strangers, not the three tested here). A reverberant copy of a
held-out utterance is accepted, a stranger at 10 dB is rejected, silence and noise alone are "too little speech";
the shipped d-vector cohort loads and is aligned with the GMM-UBM cohort; a missing package is named.
Full numbers: tests/benchmarks/bench_real_speech.py (system dps-dvector).
"""

import json
import sys

import numpy as np
import pytest
import soundfile as sf

from agents.acoustic.speaker import cohort as cohort_mod
from agents.acoustic.speaker import dvector as D
from agents.acoustic.speaker import vad
from agents.acoustic.speaker.decision import UNKNOWN
from agents.acoustic.speaker.room_db import RoomSpeakerDB, UBMSpeakerConfig
from tests.speaker.test_real_speech import DATA, ENROLL, FS, HELD_OUT, STRANGERS, batch_dir, clip, run_cli
# the GMM-UBM's room cases, collected here again: pytest runs them with this module's ``db`` (the d-vector backend)
from tests.speaker.test_real_speech import (test_no_speech_is_too_little_speech,  # noqa: F401
                                            test_reverberant_held_out_utterance_accepted,
                                            test_stranger_at_10_db_rejected)


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    root = tmp_path_factory.mktemp("dvector") / "db"
    d = RoomSpeakerDB(root, cfg=UBMSpeakerConfig.for_backend("dvector"))
    d.enroll_many({n: ([(clip(s), FS) for s in stems], stems) for n, stems in ENROLL.items()})
    return RoomSpeakerDB(root).load()


def test_shipped_dvector_cohort_loads_aligned_with_the_cohort():
    c = D.load_cohort()
    coh = cohort_mod.load()
    c.check_aligned(coh)                                   # same voices, signals, order
    assert c.E.shape == (len(coh.speaker), D.EMBEDDING_DIM)
    np.testing.assert_allclose(np.linalg.norm(c.E, axis=1), 1.0, atol=1e-5)
    assert not set(c.names) & set(STRANGERS)
    assert D.DEFAULT_COHORT_EMBEDDINGS.stat().st_size < 5 * 2 ** 20
    # a signal of a cohort voice is closer to its own voice's other signals than to the others' (the encoder works)
    M = c.voice_models()
    own = np.mean([np.argmax(M @ c.E[k]) == c.speaker[k] for k in range(len(c.speaker))])
    assert own > 0.9


def test_the_embedding_of_a_clip_is_deterministic_and_unit():
    x = clip(HELD_OUT["s2414"])
    e1, e2 = D.embed(x, FS), D.embed(x, FS)
    assert e1.shape == (D.EMBEDDING_DIM,) and e1.dtype == np.float32
    np.testing.assert_allclose(e1, e2, atol=1e-6)
    assert abs(np.linalg.norm(e1) - 1.0) < 1e-5
    assert D.embed(np.zeros(FS), FS) is None and D.embed(np.zeros(100), FS) is None


def test_dvector_db_stores_the_backend_and_the_embeddings(db):
    assert db.cfg.backend == "dvector" and db.dvec is not None
    assert db.meta["dvector_cohort"]["file"] == "default"
    for n in ENROLL:
        N, _ = db.stats[n]
        assert db.embeddings[n].shape == (*N.shape[:2], D.EMBEDDING_DIM)


def test_missing_package_is_named_with_the_extra(monkeypatch, tmp_path):
    D.encoder.cache_clear()
    monkeypatch.setitem(sys.modules, "resemblyzer", None)        # import resemblyzer -> ImportError
    try:
        with pytest.raises(D.DvectorUnavailable, match=r"resemblyzer.*\.\[voice\]"):
            D.encoder()
        from agents.acoustic.speaker.database import SpeakerDBError
        d = RoomSpeakerDB(tmp_path / "db", cfg=UBMSpeakerConfig.for_backend("dvector"))
        with pytest.raises(SpeakerDBError, match="voice"):
            d.enroll_many({n: ([(clip(s), FS) for s in stems], stems) for n, stems in ENROLL.items()})
        assert not (tmp_path / "db" / "meta.json").exists()
    finally:
        D.encoder.cache_clear()


def test_cli_batch_enroll_dvector_and_identify(tmp_path, capsys):
    batch_dir(tmp_path)
    run = run_cli
    db = str(tmp_path / "db")
    assert run(["speaker", "enroll", "--batch", str(tmp_path / "batch"), "--db", db, "--method", "dvector"]) == 0
    assert "calibrated once" in capsys.readouterr().out
    meta = json.loads((tmp_path / "db" / "meta.json").read_text())
    assert meta["settings"]["ubm"]["backend"] == "dvector"
    silence = tmp_path / "silence.wav"
    sf.write(str(silence), np.zeros(2 * FS), FS)
    files = [str(DATA / f"{HELD_OUT['s1688']}.flac"), str(DATA / f"{STRANGERS[0]}.flac"), str(silence)]
    assert run(["speaker", "identify", *files, "--db", db, "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["speaker"] for r in rows] == ["s1688", UNKNOWN, vad.TOO_LITTLE_SPEECH]
    assert run(["speaker", "list", "--db", db]) == 0
    assert "fused with Resemblyzer d-vectors" in capsys.readouterr().out
