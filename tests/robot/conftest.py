"""Robot test fixtures: a small enrolled speaker database (espeak-ng voices), cached across runs."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

CACHE_DIR = Path(os.environ.get("DPS_TEST_CACHE", "/tmp/dps-test-cache"))
# espeak-ng variants whose timbre differs clearly (en+m3 and en+f1 stay unenrolled: the "unknown" voices)
ENROLLED = [("alice", "en+f3"), ("bob", "en+m7"), ("carl", "en+klatt")]
# five acquisitions per speaker, as in the paper (002 sec. 4.3)
ENROLL_TEXTS = ["The birch canoe slid on the smooth planks.", "Glue the sheet to the dark blue background.",
                "It is easy to tell the depth of a well.", "These days a chicken leg is a rare dish.",
                "Rice is often served in round bowls."]
AUTHORIZED = ["alice"]


@pytest.fixture(scope="session")
def speaker_db_dir() -> Path:
    """Directory of a speaker DB with alice, bob and carl enrolled (5 utterances each; built once per speaker-code version)."""
    from agents.acoustic.speaker import ModelConfig
    from agents.acoustic.speaker.database import SpeakerDB, SpeakerDBError
    from agents.robot.voice import have_espeak, synthesize
    if not have_espeak():
        pytest.fail("espeak-ng is not installed (Debian package espeak-ng)")
    # keyed by the enrolment set and the speaker-model code (a changed feature pipeline invalidates the cache)
    acoustic = Path(__file__).resolve().parents[2] / "agents" / "acoustic"
    code = b"".join(p.read_bytes() for p in sorted((acoustic / "speaker").glob("*.py")))
    key = hashlib.sha1(repr((ENROLLED, ENROLL_TEXTS)).encode() + code).hexdigest()[:12]
    root = CACHE_DIR / f"robot_speakers_{key}"
    try:
        db = SpeakerDB(root).load()
        if db.names() == sorted(n for n, _ in ENROLLED):
            return root
    except SpeakerDBError:
        pass
    tmp = CACHE_DIR / f"robot_speakers_{key}.{os.getpid()}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    voices = CACHE_DIR / "robot_voices"
    voices.mkdir(parents=True, exist_ok=True)
    try:
        # 16 mixtures per state, not the default 32: five 1.5 s sentences per speaker are ~750 speech
        # frames, and with 32 mixtures (23 after the cap) carl's model scored his own reply 20 nats/frame
        # below the background (measured). The separation of this small database is thin either way:
        # carl's reply scores 0.5 nats/frame above the threshold.
        db = SpeakerDB(tmp, model_cfg=ModelConfig(n_mix=16))
        for name, voice in ENROLLED:
            db.enroll(name, [(synthesize(t, voice, 16000, voices), 16000) for t in ENROLL_TEXTS])
        shutil.rmtree(root, ignore_errors=True)
        tmp.rename(root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for old in CACHE_DIR.glob("robot_speakers_*"):  # databases of older speaker code
        if old != root and not old.name.endswith(".tmp"):
            shutil.rmtree(old, ignore_errors=True)
    return root
