"""Ghosts of the historical background: foreground left where an object *was* (002 sec. 3).

When an object that the history had (partly) absorbed leaves - a person who stood still, a box
moved away, anything present during warm-up - the history still shows it, so Eq. 2 marks its old
place as foreground although nothing is there: a ghost, which would otherwise fade only at the rate
alpha of Eq. 1. A real object has its full contrast edge in the *current* frame along its outline;
the history holds at most a faded copy of it. A ghost's outline edge is only in the history. With
``g(I)`` the gradient magnitude (3x3 Sobel, dilated 5x5 to tolerate the +-2 px of the cleaned
mask), averaged along the blob's outer border::

    edge_ratio = mean_border g(Y_t) / mean_border g(history)

Floor texture adds the same amount to both, so a ghost sits near 1 (measured 1.0-1.1 on the
simulator's tiled floor) and a walking person well above (1.5-2.2). The detector (``detect.py``)
calls a blob a ghost only when it is also static (almost no pixel changed by more than ``floor_y``
since the last frame: a robot leaving its dock is in the history too, but it moves) and its ratio is
below ``ghost_ratio``; ghosts are dropped and their pixels merged into the history at once
(``HistoricalBackground.absorb``).
"""
from __future__ import annotations

import cv2
import numpy as np

from agents.vision.blobs import Blob

_DIL = cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5))


def _grad(img: np.ndarray) -> np.ndarray:
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.dilate(cv2.magnitude(gx, gy), _DIL)


def edge_ratio(y: np.ndarray, history: np.ndarray, blob: Blob, pad_px: int = 3) -> float:
    """Border edge strength of the frame over that of the history (module docstring).

    y, history: (H, W) float32 luminance and historical background; blob with ``border_px``.
    Returns the ratio (inf if the history has no edge there).
    """
    if blob.border_px is None or len(blob.border_px) == 0:
        return float("inf")
    H, W = y.shape
    x, yy, w, h = blob.bbox_px
    x0, y0 = max(x - pad_px, 0), max(yy - pad_px, 0)
    x1, y1 = min(x + w + pad_px, W), min(yy + h + pad_px, H)
    gc = _grad(np.ascontiguousarray(y[y0:y1, x0:x1]))
    gh = _grad(np.ascontiguousarray(history[y0:y1, x0:x1]))
    u = blob.border_px[:, 0] - x0
    v = blob.border_px[:, 1] - y0
    c, hh = float(gc[v, u].mean()), float(gh[v, u].mean())
    return c / hh if hh > 1e-6 else float("inf")
