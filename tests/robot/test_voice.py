"""Voice verification with espeak-ng voices, the simulated microphone and the HMM speaker models."""

import numpy as np
import pytest
import soundfile as sf

from agents.robot.voice import VoiceConfig, VoiceVerifier, heard_at_mic, speech_rms, verdict
from tests.robot.conftest import AUTHORIZED, CACHE_DIR


def _verifier(db_dir, **kw):
    return VoiceVerifier(VoiceConfig(speaker_db=str(db_dir), authorized=AUTHORIZED,
                                     cache_dir=str(CACHE_DIR / "robot_voices"), **kw))


def test_mic_level_follows_spherical_spreading():
    rng = np.random.default_rng(0)
    x = np.sin(2 * np.pi * 300 * np.arange(16000) / 16000)
    y1 = heard_at_mic(x, 16000, 65.0, 1.0, -50.0, rng)
    y4 = heard_at_mic(x, 16000, 65.0, 4.0, -50.0, rng)
    assert 20 * np.log10(speech_rms(y1, 16000) / speech_rms(y4, 16000)) == pytest.approx(20 * np.log10(4), abs=0.01)
    n = heard_at_mic(np.zeros(16000) + 1e-9, 16000, -200, 1.0, 35.0, rng)
    assert 20 * np.log10(np.std(n)) + 120 == pytest.approx(35.0, abs=0.2)


def test_verdicts():
    assert verdict("alice", ["alice"]) == "authorized alice"
    assert verdict("dave", ["alice"]) == "unauthorized"
    assert verdict("unknown", ["alice"]) == "unknown"


def test_prompt_is_written_as_wav(tmp_path, speaker_db_dir):
    p = _verifier(speaker_db_dir).prompt("Please state your name.", tmp_path)
    x, fs = sf.read(p)
    assert fs > 8000 and len(x) / fs > 0.5


@pytest.mark.parametrize("voice,text,expected", [
    ("en+f3", "Hello, my name is Alice and I work here.", "authorized alice"),        # enrolled, allowed
    ("en+klatt", "Good evening, I am Carl and I am checking the doors of the store.",
     "unauthorized"),                                                                  # enrolled, not allowed
    ("en+m3", "I am just looking around, nothing to see.", "unknown"),                # not enrolled
    ("en+f1", "I am just looking around, nothing to see.", "unknown"),                # not enrolled
])
def test_enrolled_voice_named_unenrolled_unknown(speaker_db_dir, voice, text, expected):
    ver = _verifier(speaker_db_dir)
    reply = ver.simulated_reply(text, voice, level_db_at_1m=65.0, distance_m=1.5)
    res = ver.identify(reply, 16000)
    assert res.verdict == expected, res


def test_no_reply_is_unknown(speaker_db_dir):
    ver = _verifier(speaker_db_dir)
    assert ver.identify(None, 16000).verdict == "unknown"
    assert ver.identify(np.zeros(0), 16000).verdict == "unknown"
