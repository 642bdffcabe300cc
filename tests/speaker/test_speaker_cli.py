"""``dps speaker enroll|identify|list|remove`` through argparse, on wav files of synthetic voices."""

import argparse
import json

import pytest

from agents.acoustic import speaker_cli
from tests.speaker import _scenes as S
from tests.speaker.conftest import ENROLLED, held_out


def run(argv):
    p = argparse.ArgumentParser(prog="dps")
    speaker_cli.add_commands(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    return args.func(args)


def wav(tmp_path, voice, text_id, name=None):
    return str(S.write_wav(tmp_path / (name or f"{voice.name}_{text_id}.wav"), held_out(voice, text_id)))


def test_identify_list_remove(db_copy, tmp_path, capsys):
    db = str(db_copy)
    assert run(["speaker", "identify", wav(tmp_path, ENROLLED[1], 14), "--db", db]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "bob" and "threshold" in out[1] and len(out) == 2 + len(ENROLLED)
    assert run(["speaker", "identify", wav(tmp_path, S.VOICES[9], 14), "--db", db, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["speaker"] == "unknown" and set(r["scores"]) == {v.name for v in ENROLLED}
    assert run(["speaker", "list", "--db", db]) == 0
    out = capsys.readouterr().out
    assert all(v.name in out for v in ENROLLED) and "5 utterances" in out
    # three speakers (< text_independent_min_speakers): the calibration's EER and its equal-error threshold
    assert "calibration: equal error rate" in out and "threshold at the equal-error point" in out, out
    assert run(["speaker", "remove", "bob", "--db", db]) == 0
    assert run(["speaker", "list", "--db", db]) == 0
    assert "bob" not in capsys.readouterr().out.replace("removed bob", "")


def test_enroll_from_files_and_env_default(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DPS_SPEAKER_DB", str(tmp_path / "envdb"))
    files = [str(S.write_wav(tmp_path / f"a{i}.wav", S.utterance(ENROLLED[0], [2 * i, 2 * i + 1]))) for i in range(5)]
    assert run(["speaker", "enroll", "alice", *files]) == 0
    assert "enrolled alice: 5 utterances" in capsys.readouterr().out
    assert (tmp_path / "envdb" / "meta.json").exists()
    assert run(["speaker", "identify", wav(tmp_path, ENROLLED[0], 12)]) == 0
    assert capsys.readouterr().out.splitlines()[0] == "alice"


def test_errors_are_messages_not_tracebacks(tmp_path, capsys):
    empty = str(tmp_path / "none")
    assert run(["speaker", "identify", wav(tmp_path, ENROLLED[0], 10), "--db", empty]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dps speaker: error:") and "no speaker database" in err
    assert run(["speaker", "list", "--db", empty]) == 0
    assert "no speakers enrolled" in capsys.readouterr().out
    assert run(["speaker", "enroll", "x", str(tmp_path / "missing.wav"), "--db", empty]) == 2
    assert "missing.wav: cannot read audio" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "meta.json").write_text("{oops")
    assert run(["speaker", "identify", wav(tmp_path, ENROLLED[0], 10), "--db", str(tmp_path / "bad")]) == 2
    assert "corrupt metadata" in capsys.readouterr().err
    assert run(["speaker", "remove", "nobody", "--db", str(tmp_path / "bad")]) == 2


def test_help_is_useful():
    p = argparse.ArgumentParser(prog="dps")
    speaker_cli.add_commands(p.add_subparsers(dest="cmd"))
    for cmd in ("enroll", "identify", "list", "remove"):
        with pytest.raises(SystemExit) as e:
            p.parse_args(["speaker", cmd, "--help"])
        assert e.value.code == 0
