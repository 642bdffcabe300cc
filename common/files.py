"""Files written so that no reader, and no process killed meanwhile, ever sees one half-written (caches,
snapshots, id marks): a temporary file in the same directory, flushed and synced, renamed over the target
(``os.replace``, atomic on POSIX), then the directory synced so the rename itself survives a power cut.

The temporary file is ``.<name>.tmp-<pid>`` (:func:`temporary_files` finds those a killed writer left behind).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def atomic_write(path: str | Path, data: bytes | Callable[[BinaryIO], object]) -> None:
    """Replace ``path`` by ``data`` (bytes, or ``write(f)`` filling a binary file). A failed write leaves ``path``
    as it was and removes the temporary file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            if isinstance(data, (bytes, bytearray, memoryview)):
                f.write(data)
            else:
                data(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_files(path: str | Path) -> list[Path]:
    """The temporary files of ``path`` that writers killed while writing left behind."""
    path = Path(path)
    return sorted(path.parent.glob(f".{path.name}.tmp-*"))
