"""Speaker id on real read speech (LibriSpeech clips in tests/data/realspeech/, README there), issue 21.

Two enrolled speakers (5 clean utterances each, 3-8 s) with the shipped cohort (57 LibriSpeech strangers; the three
strangers used here are not among them, agents/acoustic/speaker/cohort/README.md). A held-out utterance of an
enrolled speaker through a reverberant room is accepted as that speaker; a stranger at 10 dB (white noise, and
through a room) is rejected; silence and noise alone are "too little speech" answers, not exceptions.
Full numbers: tests/benchmarks/bench_real_speech.py.
"""

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from agents.acoustic.speaker import vad
from agents.acoustic.speaker.augment import room_copy
from agents.acoustic.speaker.decision import UNKNOWN
from agents.acoustic.speaker.room_db import RoomSpeakerDB

DATA = Path(__file__).resolve().parents[1] / "data" / "realspeech"
FS = 16000
ENROLL = {"s2414": ["2414-128291-0000", "2414-128291-0003", "2414-128291-0006", "2414-128291-0008", "2414-128291-0009"],
          "s1688": ["1688-142285-0002", "1688-142285-0003", "1688-142285-0004", "1688-142285-0008", "1688-142285-0009"]}
HELD_OUT = {"s2414": "2414-128291-0007", "s1688": "1688-142285-0005"}
STRANGERS = ["7190-90542-0000", "8226-274369-0000", "8797-294123-0000"]


def clip(stem: str) -> np.ndarray:
    x, fs = sf.read(str(DATA / f"{stem}.flac"), dtype="float64")
    assert fs == FS
    return x


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    root = tmp_path_factory.mktemp("realspeech") / "db"
    d = RoomSpeakerDB(root)
    d.enroll_many({n: ([(clip(s), FS) for s in stems], stems) for n, stems in ENROLL.items()})
    return RoomSpeakerDB(root).load()


def test_shipped_cohort_excludes_test_voices(db):
    voices = set(db.cohort.names)
    assert len(voices) == 57
    assert not voices & set(STRANGERS)
    assert not any(v.split("-")[0] in ("2414", "1688") for v in voices)


@pytest.mark.parametrize("name", sorted(HELD_OUT))
def test_reverberant_held_out_utterance_accepted(db, name):
    rng = np.random.default_rng(7)
    y = room_copy(clip(HELD_OUT[name]), 0.5, 2.0, 20.0, rng)       # RT60 0.5 s, 2 m, 20 dB
    r = db.identify(y, FS)
    assert r.status == "ok"
    assert r.name == name, (r.best, r.score, r.threshold, r.scores)


@pytest.mark.parametrize("stem", STRANGERS)
def test_stranger_at_10_db_rejected(db, stem):
    rng = np.random.default_rng(11)
    for rt60 in (None, 0.4):
        y = room_copy(clip(stem), rt60, 2.0, 10.0, rng)
        r = db.identify(y, FS)
        assert r.status == "ok"
        assert r.name == UNKNOWN, (rt60, r.best, r.score, r.threshold)


def test_no_speech_is_too_little_speech(db):
    rng = np.random.default_rng(3)
    for x in (np.zeros(3 * FS), 0.1 * rng.standard_normal(3 * FS), np.zeros(100)):
        r = db.identify(x, FS)
        assert r.name == vad.TOO_LITTLE_SPEECH and r.status == vad.TOO_LITTLE_SPEECH and r.best is None
        assert r.n_frames < db.cfg.min_speech_s / db.feature_cfg.hop_s


def test_webrtc_vad_finds_speech_in_speech_not_in_silence():
    x = clip(HELD_OUT["s2414"])
    v = vad.webrtc_speech(x, FS)
    assert v.shape == (x.size // 160,)
    assert v.mean() > 0.5
    assert not vad.webrtc_speech(np.zeros(FS), FS).any()
    with pytest.raises(ValueError, match="fs_hz=22050"):
        vad.webrtc_speech(x, 22050)


def batch_dir(tmp_path: Path) -> Path:
    """``tmp_path/batch/<speaker>/`` with the enrolment clips of ENROLL (the layout ``--batch`` takes)."""
    import shutil

    for name, stems in ENROLL.items():
        (tmp_path / "batch" / name).mkdir(parents=True)
        for s in stems:
            shutil.copy(DATA / f"{s}.flac", tmp_path / "batch" / name)
    return tmp_path / "batch"


def run_cli(argv: list[str]) -> int:
    """``dps speaker ...`` in this process (the CLI's parser and handler)."""
    import argparse

    from agents.acoustic import speaker_cli
    p = argparse.ArgumentParser(prog="dps")
    speaker_cli.add_commands(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    return args.func(args)


def test_cli_batch_enroll_and_identify_many(tmp_path, capsys):
    """``dps speaker enroll --batch DIR`` (one folder per speaker, one calibration) and ``identify`` of many files
    (table, JSON lines), progress on stderr."""
    import json

    batch_dir(tmp_path)
    run = run_cli
    db = str(tmp_path / "db")
    assert run(["speaker", "enroll", "--batch", str(tmp_path / "batch"), "--db", db]) == 0
    cap = capsys.readouterr()
    assert "enrolled s1688: 5 utterances" in cap.out and "enrolled s2414: 5 utterances" in cap.out
    assert "calibrated once" in cap.out and "enrollment utterances (with room copies): 10/10" in cap.err
    meta = json.loads((tmp_path / "db" / "meta.json").read_text())
    assert meta["method"] == "gmm-ubm" and sorted(meta["speakers"]) == ["s1688", "s2414"]
    silence = tmp_path / "silence.wav"
    sf.write(str(silence), np.zeros(2 * FS), FS)
    files = [str(DATA / f"{HELD_OUT['s1688']}.flac"), str(DATA / f"{STRANGERS[0]}.flac"), str(silence)]
    assert run(["speaker", "identify", *files, "--db", db, "--json"]) == 0
    cap = capsys.readouterr()
    rows = [json.loads(line) for line in cap.out.splitlines()]
    assert [r["file"] for r in rows] == files
    assert [r["speaker"] for r in rows] == ["s1688", UNKNOWN, vad.TOO_LITTLE_SPEECH]
    assert "identifying: 3/3" in cap.err
    assert run(["speaker", "identify", *files, str(tmp_path / "missing.wav"), "--db", db]) == 1   # a bad file is a row
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["file", "speaker", "best"] and len(out) == 5 and "cannot read audio" in out[4]
    assert run(["speaker", "list", "--db", db]) == 0
    assert "GMM-UBM speaker models (cohort of 57 voices)" in capsys.readouterr().out
    assert run(["speaker", "enroll", "--batch", str(tmp_path / "nothing"), "--db", db]) == 2
    assert "--batch" in capsys.readouterr().err
