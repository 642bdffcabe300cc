"""Historical background subtraction on luminance (002 section 3, Eq. 1-2).

The static vision agent keeps, per pixel of the luminance image Y (the Y channel of YUV,
BT.601: ``Y = 0.299 R + 0.587 G + 0.114 B``, grey levels 0..255):

- the *history* (historical background), a running average with rate alpha (002 Eq. 1)::

      history_t = history_{t-1} * (1 - alpha) + Y_t * alpha

- a running variance ``var`` of the pixel (``stdDev = sqrt(var)``) with its own rate beta::

      background pixels:  var_t = var_{t-1} (1 - beta)   + d_t^2 beta,   d_t = Y_t - history_{t-1}
      foreground pixels:  var_t = var_{t-1} (1 - beta f) + e_t^2 beta f,
                          e_t^2 = min(d_t^2, D_t^2 / 2, D_{t-1}^2 / 2),  D_t = Y_t - Y_{t-1},
                          f = fg_var_factor

  On background pixels this is the running variance about the history. On foreground pixels the
  deviation is capped by the frame-to-frame change of this and the previous frame
  (``E[D^2] / 2`` is the variance of a pixel whose values are independent from frame to frame;
  taking two frames ignores the one-off jump of an object that arrives and stays): clutter that
  keeps moving - the paper's waving leaves - still teaches the pixel its stdDev, while an object
  that stopped (a box moved and left, a standing person) does not inflate it, so it is absorbed
  at the rate alpha of Eq. 1 alone;

- the foreground (002 Eq. 2, with a small floor so static pixels never fire on sensor noise)::

      |Y_t - g_t history_{t-1}| > max(c * stdDev_{t-1}, floor_y)

  where ``g_t`` is the frame's global brightness ratio to the history over the previous frame's
  background pixels (``gain_compensation``; an extension, g = 1 in 002): lighting that drifts
  faster than alpha follows would otherwise leave a lag of (drift rate / alpha) grey levels;

Every pixel's history is updated (foreground included), so an object that is moved and then
stays is merged into the background: a luminance step D is foreground while
``D (1 - alpha)^k > max(c * stdDev, floor_y)`` (see ``absorption_frames``).

During warm-up (the first ``warmup_frames`` frames) both rates are ``max(rate, 1/(n+1))``
(a cumulative mean/variance), so the statistics converge in a few frames instead of 1/alpha. With
``warmup_median`` the history is then restarted from the per-pixel temporal median of the warm-up
frames and the variance from their MAD (``(1.4826 MAD)^2``): people walking through the scene
during warm-up occupy a pixel in fewer than half of the frames, so they leave no ghost.

Extension (not in 002): clothes whose luminance equals the background's (a yellow head against a
light wall) vanish from a Y-only test, so with ``chroma_floor > 0`` the chroma (U, V) of the
frame keeps its own Eq. 1 history and a pixel also fires where
``|(U, V)_t - history_UV| > chroma_floor`` (no per-pixel stdDev on chroma: cheap, and waving clutter
changes mostly in luminance). ``chroma_floor = 0`` is the paper's Y-only algorithm.

Everything is float32 and updated in place with OpenCV primitives; one call costs a handful of
passes over the image (about 1.5 ms at 640x480 on one core for Y, plus ~0.5 ms for the chroma test
at ``chroma_step_px = 2``).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


_UV_SUM = np.array([[0.0, 1.0, 1.0]], np.float32)
_ERODE3 = np.ones((3, 3), np.uint8)


class BackgroundConfig(BaseModel):
    """Parameters of the historical background (002 Eq. 1-2)."""

    model_config = ConfigDict(extra="forbid")

    alpha: float = Field(0.005, gt=0, le=1, description="history rate of 002 Eq. 1 (per frame)")
    beta: float | None = Field(
        None, gt=0, le=1, description="variance rate per frame; None = same as alpha"
    )
    c: float = Field(3.0, gt=0, description="threshold in standard deviations (002 Eq. 2)")
    floor_y: float = Field(
        14.0, ge=0, description="minimum threshold in grey levels so static pixels never fire"
    )
    fg_var_factor: float = Field(
        0.5, ge=0, le=1, description="variance rate multiplier on foreground pixels"
    )
    init_std_y: float = Field(
        2.0, ge=0, description="initial per-pixel standard deviation (grey levels)"
    )
    warmup_frames: int = Field(
        30, ge=0, description="frames using a cumulative-mean rate 1/(n+1) before alpha/beta"
    )
    chroma_floor: float = Field(
        20.0, ge=0, description="chroma test: |(U, V) - history_UV| above this also fires (0 = Y only, "
        "as in 002)",
    )
    chroma_step_px: int = Field(
        2, ge=1, le=4, description="chroma test on every k-th pixel of every k-th row (cost / k^2)"
    )
    gain_compensation: bool = Field(
        True, description="compare Y with gain * history, gain = the frame's global brightness ratio"
    )
    warmup_median: bool = Field(
        True, description="at the end of warm-up, restart history/stdDev from the per-pixel median/MAD"
    )


def luminance(bgr: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Luminance Y (BT.601, the Y of YUV) of a BGR image.

    bgr: (H, W, 3) uint8 BGR, or (H, W) already grey. Returns (H, W) float32 grey levels 0..255
    (written into ``out`` if given).
    """
    if bgr.ndim == 3:
        if bgr.shape[2] != 3:
            raise ValueError(f"frame: expected 3 colour channels, got shape {bgr.shape}")
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)  # same coefficients as Y of YUV
    elif bgr.ndim == 2:
        grey = bgr
    else:
        raise ValueError(f"frame: expected (H, W, 3) or (H, W), got shape {bgr.shape}")
    if out is None:
        return grey.astype(np.float32)
    np.copyto(out, grey, casting="unsafe")
    return out


def absorption_frames(step_y: float, alpha: float, threshold_y: float) -> float:
    """Frames after which a luminance step of ``step_y`` stops being foreground (002 Eq. 1).

    After the step, ``|Y - history_{k}| = step_y * (1 - alpha)^k`` (Eq. 1 applied k times), so the
    pixel is foreground while that exceeds ``threshold_y`` (Eq. 2's ``max(c stdDev, floor)``,
    assumed constant): k* = ln(threshold_y / step_y) / ln(1 - alpha). Returns k* (float, frames;
    0 if the step is below threshold).
    """
    if step_y <= threshold_y:
        return 0.0
    return math.log(threshold_y / step_y) / math.log(1.0 - alpha)


def median_mad_u8(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel temporal median and median absolute deviation of (N, H, W) uint8 frames, (H, W) float32 each.

    Equal to ``np.median(stack, 0)`` and ``np.median(|stack - median|, 0)`` but about twice as fast (integer
    sorts on doubled values: ``2 median`` and ``|2 stack - 2 median|`` are exact int16), which is most of the
    end of the warm-up, i.e. of the agent's start-up.
    """
    n = stack.shape[0]
    lo, hi = (n - 1) // 2, n // 2  # the middle element(s) of a sorted column
    s = np.sort(stack, axis=0)
    med2 = s[lo].astype(np.int16) + s[hi]  # 2 * median
    d = np.abs(2 * stack.astype(np.int16) - med2)  # 2 * |stack - median|
    d.sort(axis=0)
    return 0.5 * med2.astype(np.float32), 0.25 * (d[lo].astype(np.float32) + d[hi])


class HistoricalBackground:
    """Per-pixel history and variance state (002 Eq. 1-2); call ``apply`` once per frame."""

    def __init__(self, config: BackgroundConfig | None = None) -> None:
        self.config = config or BackgroundConfig()
        self.history: np.ndarray | None = None  # (H, W) float32 grey levels
        self.var: np.ndarray | None = None  # (H, W) float32 grey levels^2
        self.n_frames = 0
        self.gain = 1.0  # g_t of the last frame
        self._bufs: dict[str, np.ndarray] = {}
        self._prev: np.ndarray | None = None  # Y_{t-1}
        self._prev_c2: np.ndarray | None = None  # D_{t-1}^2 / 2
        self._warm: list[np.ndarray] = []  # warm-up luminance frames (uint8) for the median
        self._uv_hist: np.ndarray | None = None  # (H/2, W/2, 3) float32 YUV history (chroma test)

    @property
    def std(self) -> np.ndarray | None:
        """Per-pixel standard deviation (H, W) float32 grey levels, or None before any frame."""
        return None if self.var is None else np.sqrt(self.var)

    @property
    def warmed_up(self) -> bool:
        return self.n_frames >= self.config.warmup_frames

    def reset(self) -> None:
        self.history = None
        self.var = None
        self.n_frames = 0
        self._bufs = {}
        self._prev = None
        self._prev_c2 = None
        self._uv_hist = None

    def _gain(self, y: np.ndarray) -> float:
        """Global brightness ratio g = median(Y / history) over last frame's background pixels.

        Sampled on every 8th pixel and row (the median ignores objects that have just appeared and
        are not yet foreground); clipped to [0.5, 2]. Lighting that drifts faster than alpha can
        follow scales the whole image; ``Y - g history`` removes that common factor.
        """
        ys, hs = y[::8, ::8], self.history[::8, ::8]
        ok = (self._bufs["fg"][::8, ::8] == 0) & (hs > 8.0)
        if np.count_nonzero(ok) < 16:
            return 1.0
        return float(np.clip(np.median(ys[ok] / hs[ok]), 0.5, 2.0))

    def _chroma(self, frame: np.ndarray, alpha: float) -> np.ndarray:
        """Chroma foreground (H, W) uint8 (Eq. 1 history on U, V; Y unused).

        With ``chroma_step_px = 2`` the test runs on every second pixel of every second row
        (nearest-neighbour decimation, no blending across edges) and is upsampled by
        nearest neighbour, then eroded by one pixel (the block halo): a quarter of the cost.
        """
        H, W = frame.shape[:2]
        k = self.config.chroma_step_px
        src = frame if k == 1 else cv2.resize(frame, (W // k, H // k), interpolation=cv2.INTER_NEAREST)
        yuv = cv2.cvtColor(src, cv2.COLOR_BGR2YUV)
        if self._uv_hist is None:
            self._uv_hist = yuv.astype(np.float32)
            self._uv_cur = np.empty_like(self._uv_hist)
            self._uv_buf = np.empty_like(self._uv_hist)
        cur, diff = self._uv_cur, self._uv_buf
        np.copyto(cur, yuv, casting="unsafe")
        cv2.subtract(cur, self._uv_hist, diff)
        cv2.multiply(diff, diff, diff)
        dist2 = cv2.transform(diff, _UV_SUM)  # (U - hU)^2 + (V - hV)^2
        cv2.accumulateWeighted(cur, self._uv_hist, alpha)
        cmask = cv2.compare(dist2, self.config.chroma_floor**2, cv2.CMP_GT)
        if k == 1:
            return cmask
        full = cv2.resize(cmask, (W, H), interpolation=cv2.INTER_NEAREST)
        return cv2.erode(full, _ERODE3)  # drop the up-to-k-1 px block halo at the edges

    def _restart_from_median(self) -> None:
        stack = np.stack(self._warm)  # (N, H, W) uint8
        self._warm = []
        med, mad = median_mad_u8(stack)
        self.history[:] = med
        np.maximum((1.4826 * mad) ** 2, self.config.init_std_y**2, out=self.var)

    def state(self) -> tuple[dict[str, np.ndarray], dict]:
        """The whole state as (arrays by name, JSON-able scalars) to store it (``load_state`` restores it);
        the learned background of a deterministic warm-up is cached across runs this way (``warmup_cache.py``)."""
        arrays, scalars = {}, {}
        for k, v in self.__dict__.items():
            if k == "config":
                continue
            if isinstance(v, np.ndarray):
                arrays[f"a.{k}"] = v
            elif isinstance(v, dict):
                arrays.update({f"d.{k}.{n}": a for n, a in v.items()})
                scalars.setdefault("dicts", []).append(k)
            elif isinstance(v, list):
                arrays.update({f"l.{k}.{i:04d}": a for i, a in enumerate(v)})
                scalars.setdefault("lists", []).append(k)
            else:
                scalars[k] = v
        return arrays, scalars

    def load_state(self, arrays: dict[str, np.ndarray], scalars: dict) -> None:
        """Restore a state from :meth:`state` (same config)."""
        for k in scalars.get("dicts", []):
            setattr(self, k, {})
        for k in scalars.get("lists", []):
            setattr(self, k, [])
        for k, v in scalars.items():
            if k not in ("dicts", "lists"):
                setattr(self, k, v)
        for name in sorted(arrays):
            kind, rest = name.split(".", 1)
            v = np.array(arrays[name])
            if kind == "a":
                setattr(self, rest, v)
            elif kind == "d":
                k, n = rest.split(".", 1)
                getattr(self, k)[n] = v
            else:
                getattr(self, rest.split(".", 1)[0]).append(v)

    def _init(self, y: np.ndarray) -> None:
        cfg = self.config
        self._warm = [cv2.convertScaleAbs(y)] if cfg.warmup_median else []
        shape = y.shape
        self.history = y.copy()
        self.var = np.full(shape, cfg.init_std_y**2, np.float32)
        self._prev = y.copy()
        self._prev_c2 = np.zeros(shape, np.float32)
        for name in ("y", "d", "d2", "thr2", "e2", "c2"):
            self._bufs[name] = np.empty(shape, np.float32)
        self._bufs["fg"] = np.empty(shape, np.uint8)
        self._bufs["fl"] = np.empty(shape, np.uint8)

    def apply(self, frame: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Foreground of one frame, then update history and variance.

        frame: (H, W, 3) uint8 BGR or (H, W) luminance. Returns the foreground mask (H, W) uint8,
        255 = foreground (002 Eq. 2 against history_{t-1}, stdDev_{t-1}); the first frame only
        initialises the state and returns an empty mask. The returned array is an internal buffer
        overwritten by the next call unless ``out`` is given.
        """
        cfg = self.config
        if self.history is not None and frame.shape[:2] != self.history.shape:
            raise ValueError(
                f"frame: shape {frame.shape[:2]} differs from the background {self.history.shape}"
            )
        if self.history is None:
            self._init(luminance(frame))
            self.n_frames = 1
            fg = self._bufs["fg"]
            fg[:] = 0
            if out is not None:
                out[:] = 0
                return out
            return fg
        b = self._bufs
        y = luminance(frame, b["y"])
        n = self.n_frames
        alpha = max(cfg.alpha, 1.0 / (n + 1)) if n < cfg.warmup_frames else cfg.alpha
        beta0 = cfg.beta if cfg.beta is not None else cfg.alpha
        beta = max(beta0, 1.0 / (n + 1)) if n < cfg.warmup_frames else beta0

        d, d2, thr2, fg = b["d"], b["d2"], b["thr2"], b["fg"]
        self.gain = self._gain(y) if cfg.gain_compensation else 1.0
        if self.gain == 1.0:
            cv2.subtract(y, self.history, d)  # d = Y_t - history_{t-1}
        else:
            cv2.scaleAdd(self.history, -self.gain, y, d)  # d = Y_t - g history_{t-1}
        cv2.multiply(d, d, d2)  # d^2
        # thr^2 = max(c^2 var_{t-1}, floor^2)   (002 Eq. 2 squared)
        cv2.max(cv2.multiply(self.var, cfg.c * cfg.c, thr2), cfg.floor_y**2, thr2)
        cv2.compare(d2, thr2, cv2.CMP_GT, fg)  # 255 where |d| > max(c stdDev, floor)
        if cfg.chroma_floor > 0 and frame.ndim == 3:
            cv2.bitwise_or(fg, self._chroma(frame, alpha), fg)

        # background: var_t = var (1 - beta) + d^2 beta
        bgm = b["fl"]
        cv2.bitwise_not(fg, bgm)
        cv2.accumulateWeighted(d2, self.var, beta, mask=bgm)
        if cfg.fg_var_factor > 0.0:
            # foreground: e^2 = min(d^2, (Y_t - Y_{t-1})^2 / 2), rate beta * f
            e2, c2 = b["e2"], b["c2"]
            cv2.subtract(y, self._prev, c2)
            cv2.multiply(c2, c2, c2, scale=0.5)  # (Y_t - Y_{t-1})^2 / 2
            cv2.min(c2, self._prev_c2, e2)  # a change must last two frames (not a one-off step)
            cv2.min(e2, d2, e2)
            cv2.accumulateWeighted(e2, self.var, beta * cfg.fg_var_factor, mask=fg)
            b["c2"], self._prev_c2 = self._prev_c2, c2
        # keep Y_t for the next frame's change (swap buffers, no copy)
        b["y"], self._prev = self._prev, y
        # history_t = history_{t-1} (1 - alpha) + Y_t alpha   (002 Eq. 1), every pixel
        cv2.accumulateWeighted(y, self.history, alpha)
        self.n_frames = n + 1
        if cfg.warmup_median and n < cfg.warmup_frames:
            self._warm.append(cv2.convertScaleAbs(y))
            if self.n_frames == cfg.warmup_frames:
                self._restart_from_median()
        if out is not None:
            np.copyto(out, fg)
            return out
        return fg

    @property
    def last_luminance(self) -> np.ndarray | None:
        """Y_t of the last applied frame, (H, W) float32 (do not modify)."""
        return self._prev

    @property
    def last_change2(self) -> np.ndarray | None:
        """(Y_t - Y_{t-1})^2 / 2 of the last frame, (H, W) float32 (None if fg_var_factor = 0)."""
        return self._prev_c2 if self.config.fg_var_factor > 0 else None

    def absorb(self, mask: np.ndarray, bbox_px: tuple[int, int, int, int] | None = None) -> None:
        """Merge a region into the background at once: history = Y_t there (ghost removal).

        mask: bool/uint8, (H, W) or (h, w) inside ``bbox_px`` = (x, y, w, h).
        """
        if self.history is None or self._prev is None:
            return
        if bbox_px is None:
            sel = np.asarray(mask, bool)
            self.history[sel] = self._prev[sel]
            return
        x, y, w, h = bbox_px
        sel = np.asarray(mask, bool)
        hist, cur = self.history[y : y + h, x : x + w], self._prev[y : y + h, x : x + w]
        hist[sel] = cur[sel]

    def background_image(self) -> np.ndarray:
        """The historical background as (H, W) uint8 grey (for the monitor window)."""
        if self.history is None:
            raise RuntimeError("background: no frame applied yet")
        return cv2.convertScaleAbs(self.history)
