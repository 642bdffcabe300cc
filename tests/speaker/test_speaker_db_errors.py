"""An empty, missing or corrupt speaker database fails with a clear message naming the file."""

import json

import numpy as np
import pytest

from agents.acoustic.speaker.database import SpeakerDB, SpeakerDBError
from tests.speaker.conftest import ENROLLED, FS, held_out


def x():
    return held_out(ENROLLED[0], 10)


def test_missing_db(tmp_path):
    with pytest.raises(SpeakerDBError, match="no speaker database here.*enroll"):
        SpeakerDB(tmp_path / "nothing").identify(x(), FS)


def test_empty_db(db_copy):
    db = SpeakerDB(db_copy)
    for n in ("alice", "bob", "carol"):
        db.remove(n)
    with pytest.raises(SpeakerDBError, match="empty"):
        SpeakerDB(db_copy).identify(x(), FS)
    assert SpeakerDB(db_copy).load(require_speakers=False).names() == []


@pytest.mark.parametrize("content, match", [
    (b"{not json", "meta.json: corrupt metadata"),
    (b"\xff\xfe\x00garbage", "meta.json: corrupt metadata"),
    (b"[]", "not a DPS speaker database"),
    (json.dumps({"format": "dps-speaker-db", "version": 99}).encode(), "unsupported version 99"),
])
def test_corrupt_metadata(db_copy, content, match):
    (db_copy / "meta.json").write_bytes(content)
    with pytest.raises(SpeakerDBError, match=match):
        SpeakerDB(db_copy).identify(x(), FS)


def test_metadata_missing_field(db_copy):
    meta = json.loads((db_copy / "meta.json").read_text())
    del meta["threshold"]
    (db_copy / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SpeakerDBError, match="'threshold'"):
        SpeakerDB(db_copy).load()
    meta["threshold"] = 0.0
    meta["features"]["n_mfcc"] = -3
    (db_copy / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SpeakerDBError, match="invalid settings.*n_mfcc"):
        SpeakerDB(db_copy).load()


def test_corrupt_model_file(db_copy):
    (db_copy / "models" / "bob.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(SpeakerDBError, match=r"bob\.npz: unreadable model"):
        SpeakerDB(db_copy).identify(x(), FS)


def test_missing_model_file(db_copy):
    (db_copy / "models" / "alice.npz").unlink()
    with pytest.raises(SpeakerDBError, match=r"alice\.npz: model file missing"):
        SpeakerDB(db_copy).load()


def _rewrite_npz(path, key, change):
    """Replace array ``key`` of the npz file at ``path`` by ``change(array)``."""
    with np.load(path) as z:
        d = dict(z)
    d[key] = change(d[key])
    np.savez(path, **d)


def test_model_with_bad_arrays(db_copy):
    _rewrite_npz(db_copy / "models" / "carol.npz", "covars", lambda c: -np.abs(c))
    with pytest.raises(SpeakerDBError, match=r"carol\.npz: model arrays"):
        SpeakerDB(db_copy).load()


def test_remove_unknown_name(db_copy):
    with pytest.raises(SpeakerDBError, match="no speaker named 'zoe'.*alice"):
        SpeakerDB(db_copy).remove("zoe")


def test_corrupt_fold_background(db_copy):
    (db_copy / "folds" / "_background.npz").write_bytes(b"not a zip")
    with pytest.raises(SpeakerDBError, match=r"_background\.npz: unreadable model"):
        SpeakerDB(db_copy).load()


def test_snr_estimates_of_the_wrong_shape(db_copy):
    _rewrite_npz(db_copy / "features" / "bob.npz", "snr_db", lambda v: v[:, :2])
    with pytest.raises(SpeakerDBError, match=r"bob\.npz: field 'snr_db' has shape \(5, 2\)"):
        SpeakerDB(db_copy).recalibrate()
