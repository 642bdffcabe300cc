"""Progress of long work (impulse-response precomputation, training, rendering, enrolment), shown the way the
reader can see it (issue 22): a tqdm bar on a terminal; elsewhere (a log file, journald, CI) one plain line at most
every ``interval_s`` and at the end, never ``\\r`` redraws that turn a log into one giant line.

::

    with Progress("room impulse responses", total=n) as p:
        for ...:
            p.update(1)
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any


def on_terminal(stream: IO[str] | None = None) -> bool:
    s = stream if stream is not None else sys.stderr
    try:
        return bool(s.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """``update(n)`` / ``set_text(text)``; ``close()`` (or the ``with`` block) prints the final line (unless
    ``final_line=False``: the caller says the outcome itself)."""

    def __init__(self, what: str, total: int | None = None, unit: str = "", stream: IO[str] | None = None,
                 interval_s: float = 5.0, quiet: bool = False, bar: bool | None = None, final_line: bool = True):
        self.what, self.total, self.unit = what, total, unit
        self.stream = stream if stream is not None else sys.stderr
        self.interval_s, self.quiet, self.final_line = interval_s, quiet, final_line
        self.n = 0
        self.text = ""
        self._t0 = time.monotonic()
        self._last = -1e18
        self._closed = False
        self._bar: Any = None
        if not quiet and (on_terminal(self.stream) if bar is None else bar):
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=what, unit=unit or "it", file=self.stream, leave=True,
                             dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
        else:
            self._maybe_line()

    def set_text(self, text: str) -> None:
        """A free-form state (e.g. "voices 2/3"), for work without a count."""
        self.text = text
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=True)
        else:
            self._maybe_line()

    def _line(self, final: bool = False) -> str:
        count = f"{self.n}/{self.total}" if self.total else (str(self.n) if self.n else "")
        parts = [p for p in (count + (f" {self.unit}" if self.unit and count else ""), self.text) if p]
        el = time.monotonic() - self._t0
        tail = f"done in {el:.1f} s" if final else f"{el:.0f} s"
        return f"{self.what}: {', '.join(parts + [tail])}"

    def _maybe_line(self) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            print(self._line(), file=self.stream, flush=True)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif not self.quiet and self.final_line:
            print(self._line(final=True), file=self.stream, flush=True)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


_RUNNING: dict[str, Progress] = {}


def step(what: str, i: int, n: int, quiet: bool = False) -> None:
    """Item ``i`` of ``n`` of the work ``what`` is done (for loops that report by index): a bar on a terminal,
    periodic lines elsewhere; the work's line closes at ``i == n``."""
    if quiet:
        return
    p = _RUNNING.get(what)
    if p is None:
        if len(_RUNNING) > 64:  # (work abandoned before its end: forget it)
            _RUNNING.clear()
        p = _RUNNING[what] = Progress(what, total=n)
    p.update(max(0, i - p.n))
    if i >= n:
        p.close()
        _RUNNING.pop(what, None)
