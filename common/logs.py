"""How every DPS process logs (issue 22): plain text lines, or one JSON object per line for a log collector.

``dps --log-format json ...`` (anywhere on the command line) or ``DPS_LOG_FORMAT=json`` in the environment (what
launchers pass on to the processes they spawn) selects JSON::

    {"t": "2026-12-22T05:09:40.030Z", "level": "WARNING", "process": "fusion", "agent": "fusion",
     "logger": "dps", "message": "...", "fields": {...}}

``fields`` holds what a caller passed as ``extra={...}`` to the logging call. Every process logs to standard
error (journald, a terminal, or the file its launcher points it to).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time

#: the environment variable that selects the format of every process started from here
ENV_FORMAT = "DPS_LOG_FORMAT"
FORMATS = ("text", "json")
TEXT_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"

#: attributes every LogRecord has: anything else on a record came from ``extra=`` and goes into ``fields``
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime", "taskName"}


class JsonFormatter(logging.Formatter):
    """One JSON object per record, on one line (newlines inside the message stay escaped)."""

    def __init__(self, process: str = "", agent: str = ""):
        super().__init__()
        self.process, self.agent = process, agent

    def format(self, record: logging.LogRecord) -> str:
        t = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z"
        out = {"t": t, "level": record.levelname, "process": self.process or record.processName,
               "agent": self.agent, "logger": record.name, "message": record.getMessage()}
        fields = {k: v for k, v in vars(record).items() if k not in _STANDARD and not k.startswith("_")}
        if fields:
            out["fields"] = fields
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str, ensure_ascii=False)


class _Handler(logging.StreamHandler):
    """The one handler this module installs on the root logger (recognised to be reconfigured, not doubled)."""


def log_format() -> str:
    fmt = os.environ.get(ENV_FORMAT, "text").strip().lower() or "text"
    return fmt if fmt in FORMATS else "text"


def configure(level: str | int = "INFO", process: str = "", agent: str = "", fmt: str | None = None) -> None:
    """Install (or update) the root logger's handler: ``fmt`` ``text`` or ``json`` (default: ``DPS_LOG_FORMAT``),
    ``process`` and ``agent`` named in every JSON line. Safe to call again (e.g. once the config is read)."""
    fmt = fmt or log_format()
    root = logging.getLogger()
    handler = next((h for h in root.handlers if isinstance(h, _Handler)), None)
    if handler is None:
        handler = _Handler(sys.stderr)
        root.addHandler(handler)
    handler.setFormatter(JsonFormatter(process, agent) if fmt == "json" else logging.Formatter(TEXT_FORMAT))
    try:
        root.setLevel(level.upper() if isinstance(level, str) else level)
    except (ValueError, TypeError):
        root.setLevel(logging.INFO)
        logging.getLogger("dps").warning("log_level %r is not a logging level: INFO", level)


def take_format_flag(argv: list[str]) -> list[str]:
    """``argv`` without ``--log-format X`` / ``--log-format=X`` (accepted anywhere on a ``dps`` command line);
    the format goes to the environment, so processes this one spawns log the same way. ``ValueError`` for a
    format that is not one of :data:`FORMATS`."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--log-format" or a.startswith("--log-format="):
            if "=" in a:
                value = a.split("=", 1)[1]
            elif i + 1 < len(argv):
                value = argv[i + 1]
                i += 1
            else:
                raise ValueError("--log-format needs a value: text or json")
            if value not in FORMATS:
                raise ValueError(f"--log-format {value!r}: choose text or json")
            os.environ[ENV_FORMAT] = value
        else:
            out.append(a)
        i += 1
    return out
