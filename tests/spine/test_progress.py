"""Progress of long work (issue 22): periodic plain lines when not on a terminal (never a carriage return that
turns a log file into one giant line), a final line with the total and the time."""

from __future__ import annotations

import io

from common.progress import Progress, step


def test_progress_in_a_log_is_periodic_lines_without_carriage_returns():
    out = io.StringIO()
    with Progress("room impulse responses", total=500, stream=out, interval_s=3600) as p:
        for _ in range(500):
            p.update(1)
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert len(lines) == 2  # the first update, then the final line (the interval is an hour)
    assert lines[0].startswith("room impulse responses: 1/500") and "500/500" in lines[1] and "done in" in lines[1]


def test_step_closes_its_line_at_the_end_and_quiet_prints_nothing(capsys):
    for i in range(1, 11):
        step("render cam1", i, 10)
    err = capsys.readouterr().err
    assert "\r" not in err and err.splitlines()[-1].startswith("render cam1: 10/10") and "done in" in err
    for i in range(1, 11):
        step("render cam2", i, 10, quiet=True)
    assert capsys.readouterr().err == ""


def test_progress_on_a_terminal_is_a_tqdm_bar():
    out = io.StringIO()
    with Progress("enrolment", total=5, unit="speaker", stream=out, bar=True) as p:
        for _ in range(5):
            p.update(1)
    text = out.getvalue()
    assert "enrolment" in text and "5/5" in text and "speaker" in text
