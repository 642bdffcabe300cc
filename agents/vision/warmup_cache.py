"""Cache of a simulated camera's learned background across runs (start-up time).

Before a simulated scenario starts, the vision agent learns its background from the scenario's first
``warmup_frames`` frames (``main._warm_up_before_start``). Those frames are deterministic - scenario,
seed, camera, noise seeds - so the learned state (``HistoricalBackground.state``) is stored under a key
hashing the scenario (its validated content), seed, camera model, detector config, frame count and the
code that renders and learns (simulator renderer and world, background, detector), with numpy's and
OpenCV's versions. A hit skips the rendering and the median (~1 s idle, several seconds on a busy
machine). Files: ``$DPS_CACHE_DIR/vision/<key>.npz`` (default ``~/.cache/dps/vision``), written
atomically, arrays only (no pickle); a file that cannot be read is ignored and rewritten.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import cv2
import numpy as np

_CODE = ("agents/vision/background.py", "agents/vision/detect.py", "agents/vision/blobs.py",
         "agents/vision/ghosts.py", "agents/sim/camera_render.py", "agents/sim/world.py", "agents/sim/raycast.py",
         "agents/sim/scenario.py", "agents/sim/vision_source.py")
_ROOT = Path(__file__).resolve().parents[2]


def cache_dir() -> Path:
    base = os.environ.get("DPS_CACHE_DIR")
    return (Path(base) if base else Path.home() / ".cache" / "dps") / "vision"


def warmup_key(scenario_json: str, seed: int, sensor: str, camera_json: str, detect_json: str,
               n_frames: int) -> str:
    """Hex key of one deterministic warm-up (module docstring)."""
    h = hashlib.sha1()
    for part in (scenario_json, str(seed), sensor, camera_json, detect_json, str(n_frames), np.__version__,
                 cv2.__version__):
        h.update(part.encode())
        h.update(b"\0")
    for rel in _CODE:
        p = _ROOT / rel
        h.update(p.read_bytes() if p.exists() else rel.encode())
    return h.hexdigest()[:20]


def load(key: str) -> tuple[dict[str, np.ndarray], dict] | None:
    """The stored (arrays, scalars) of ``key``, or None (absent or unreadable)."""
    path = cache_dir() / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != "__scalars__"}
            scalars = json.loads(bytes(z["__scalars__"]).decode())
        return arrays, scalars
    except (OSError, ValueError, KeyError):
        return None


def save(key: str, arrays: dict[str, np.ndarray], scalars: dict) -> None:
    """Store atomically (write a temporary file, then rename); a failure only costs the next start-up."""
    d = cache_dir()
    tmp = d / f".{key}.{os.getpid()}.tmp.npz"
    try:
        d.mkdir(parents=True, exist_ok=True)
        meta = np.frombuffer(json.dumps(scalars).encode(), dtype=np.uint8)
        np.savez(tmp, __scalars__=meta, **arrays)
        os.replace(tmp, d / f"{key}.npz")
    except OSError:
        pass
    finally:
        tmp.unlink(missing_ok=True)
