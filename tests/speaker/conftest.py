"""Shared speaker fixtures: a database with three synthetic espeak-ng voices enrolled (once per session)."""

import shutil

import pytest

from tests.speaker import _scenes as S

ENROLLED = S.VOICES[:3]          # alice, bob, carol
FS = S.FS_HZ


def enrollment_signals(voice):
    """Five acquisitions of two sentences each (sentences 0-9)."""
    return [(S.utterance(voice, [2 * i, 2 * i + 1]), FS) for i in range(5)]


def held_out(voice, text_id):
    """A 3 s held-out utterance (sentences 10+ are never used for enrollment)."""
    return S.utterance(voice, [text_id], 3.0)[: 3 * FS]


@pytest.fixture(scope="session")
def enrolled_db(tmp_path_factory):
    if not S.have_espeak():
        pytest.fail("espeak-ng is not installed (Debian package espeak-ng): needed to synthesise test voices")
    from agents.acoustic.speaker.database import SpeakerDB
    root = tmp_path_factory.mktemp("speakers") / "db"
    db = SpeakerDB(root)
    # one background training and calibration for the three (same database as enrolling one by one)
    db.enroll_many({v.name: (enrollment_signals(v), [f"{v.name}_{i}" for i in range(5)]) for v in ENROLLED})
    return root


@pytest.fixture
def db_copy(enrolled_db, tmp_path):
    """A private copy of the enrolled database (tests may modify it)."""
    dst = tmp_path / "db"
    shutil.copytree(enrolled_db, dst)
    return dst
