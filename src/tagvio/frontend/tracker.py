"""Pyramidal Lucas-Kanade (KLT) tracking with a forward-backward consistency check.

Pixels: raw image coordinates, OpenCV convention. A point is kept when the forward track
succeeds, the backward track (from the new position into the previous image) succeeds and lands
within ``max_fb_error_px`` of where it started, and the new position lies inside the image by
``border_px``. Predicted positions (from an IMU-propagated pose) seed the forward search.
``backward_check=False`` skips the backward track (half the cost): for callers that verify each
track otherwise, as the visual frontend does against the track's reference patch
(:mod:`tagvio.frontend.patches`). ``half_resolution=True`` tracks on both images reduced by 2
(``cv2.pyrDown``: the half image's pixel ``u`` is the full image's ``2 u``), ``window_px`` and
``levels`` applying to the half images: a third of the cost, for callers that refine every track
at full resolution afterwards (the visual frontend's default: 11 px window, 3 levels, the same
search range as 21 px and 3 levels at full resolution; 1.1 ms instead of 2.9 ms for 200 corners).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.frontend.visual_config import KltConfig

__all__ = ["KltConfig", "KltResult", "track_klt"]


@dataclass(frozen=True)
class KltResult:
    """``uv`` (N, 2) new positions (NaN where lost), ``ok`` (N,), ``fb_error_px`` (N,) and the
    counts of losses by reason: ``lost_klt`` (forward or backward track failed), ``lost_fb``
    (forward-backward disagreement), ``lost_border`` (left the image)."""

    uv: NDArray[np.float64]
    ok: NDArray[np.bool_]
    fb_error_px: NDArray[np.float64]
    counts: Mapping[str, int]
    curr_tracked: NDArray[np.uint8] | None = None  # ``curr`` as tracked (halved with ``half_resolution``)


def track_klt(
    prev: NDArray[np.uint8],
    curr: NDArray[np.uint8],
    uv_prev: ArrayLike,
    config: KltConfig | None = None,
    uv_pred: ArrayLike | None = None,
    prev_tracked: NDArray[np.uint8] | None = None,
) -> KltResult:
    """Track pixels ``uv_prev`` (N, 2) from image ``prev`` into ``curr`` (same shape, uint8).

    ``uv_pred`` (N, 2): predicted positions in ``curr`` used as the initial guess (rows with NaN
    fall back to ``uv_prev``). ``prev_tracked``: ``prev`` as the previous call tracked it (its
    result's ``curr_tracked``, the image reduced by 2 with ``half_resolution``): a caller tracking
    frame after frame reduces each image once instead of twice (the same result bit for bit).
    """
    cfg = config or KltConfig()
    p0 = np.asarray(uv_prev, dtype=np.float64).reshape(-1, 2)
    n = p0.shape[0]
    if n == 0:
        z = np.zeros((0, 2))
        return KltResult(z, np.zeros(0, dtype=bool), np.zeros(0), MappingProxyType(_counts(0, 0, 0)))
    win = (cfg.window_px, cfg.window_px)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.max_iterations, cfg.epsilon)
    scale = 0.5 if cfg.half_resolution else 1.0  # tracked image pixels per full-image pixel
    if cfg.half_resolution:
        prev_t = cv2.pyrDown(prev) if prev_tracked is None else prev_tracked
        curr_t = cv2.pyrDown(curr)
        if prev_t.shape != curr_t.shape:
            raise GeometryError(
                f"track_klt: prev_tracked is {prev_t.shape[1]}x{prev_t.shape[0]}, expected "
                f"{curr_t.shape[1]}x{curr_t.shape[0]} (the previous image reduced by 2)")
    else:
        prev_t, curr_t = prev, curr
    src = (scale * p0).astype(np.float32).reshape(-1, 1, 2)
    flags = 0
    guess = None
    if uv_pred is not None:
        pred = np.asarray(uv_pred, dtype=np.float64).reshape(-1, 2)
        pred = np.where(np.all(np.isfinite(pred), axis=1, keepdims=True), pred, p0)
        guess = (scale * pred).astype(np.float32).reshape(-1, 1, 2)
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(
        prev_t,
        curr_t,
        src,
        guess,
        winSize=win,
        maxLevel=cfg.levels,
        criteria=crit,
        flags=flags,
        minEigThreshold=cfg.min_eig_threshold,
    )
    uv = p1.reshape(-1, 2).astype(np.float64) / scale
    klt_ok = (st1.ravel() == 1) & np.all(np.isfinite(uv), axis=1)
    if cfg.backward_check:
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(
            curr_t,
            prev_t,
            p1,
            src.copy(),
            winSize=win,
            maxLevel=cfg.levels,
            criteria=crit,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            minEigThreshold=cfg.min_eig_threshold,
        )
        fb = np.linalg.norm(p0b.reshape(-1, 2).astype(np.float64) / scale - p0, axis=1)
        klt_ok &= st2.ravel() == 1
    else:
        fb = np.zeros(n)
    fb_ok = klt_ok & (fb <= cfg.max_fb_error_px)
    h, w = curr.shape[:2]
    b = cfg.border_px
    inside = (
        (uv[:, 0] >= b - 0.5) & (uv[:, 0] <= w - 0.5 - b) & (uv[:, 1] >= b - 0.5) & (uv[:, 1] <= h - 0.5 - b)
    )
    ok = fb_ok & inside
    uv[~ok] = np.nan
    fb[~klt_ok] = np.nan
    counts = _counts(int((~klt_ok).sum()), int((klt_ok & ~fb_ok).sum()), int((fb_ok & ~inside).sum()))
    return KltResult(uv, ok, fb, MappingProxyType(counts), cast(NDArray[np.uint8], curr_t))


def _counts(klt: int, fb: int, border: int) -> dict[str, int]:
    return {"lost_klt": klt, "lost_fb": fb, "lost_border": border}
