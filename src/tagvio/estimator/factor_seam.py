"""The seam between the window and its measurement factors.

The window (:mod:`tagvio.estimator.window`) never builds a measurement factor and never asks
which implementation one is: it holds :class:`MeasurementFactors`, each one measurement's
factors as gtsam sees them (``factors``, one or many, Python ``CustomFactor`` or built-in C++),
the keys they constrain (``keys``), the variables they own (``owned``: variables no other factor
uses, which enter and leave the window with them and are eliminated together with the state the
measurement leaves with) and the data its statistics are computed from (``stats``: the corners'
pixel errors for the reprojection RMS, the outlier threshold and the divergence test,
:func:`corner_errors_px`). What marginalization needs follows from these: the factors touching
a leaving state are linearized at the current values and the leaving keys, with the owned
variables of those factors, eliminated (the marginal then never involves an owned variable).

Tag corners have two implementations (:mod:`tagvio.estimator.corner_builtin`): the fused
Python ``CustomFactor`` per (frame, camera) (:mod:`tagvio.estimator.tag_factor`) and gtsam's
built-in projection factors, one per corner, whose known world point is an owned variable held
by a tight prior. Both give the same cost to ~1e-12 (tests/estimator/test_corner_builtin.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.tag_factor import (
    TagCornerFactorData,
    camera_of,
    corner_points_w,
    exposure_pose,
    tag_corner_residuals,
)

__all__ = ["MeasurementFactors", "ReprojectionStats", "TagCornerFactorData", "corner_errors_px"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class MeasurementFactors:
    """One measurement's factors as the window holds them (see the module docstring).

    ``factors``: what enters the graph (the first is the measurement's handle: the window finds
    the record by it); ``keys``: every variable the factors touch, ``owned`` among them;
    ``owned_values``: the owned variables' initial values (inserted with the factors);
    ``stats``: the corner data of a tag measurement (None for other kinds); ``backend``:
    ``fused`` or ``builtin`` (reported, never read by the window)."""

    factors: tuple[gtsam.NonlinearFactor, ...]
    keys: frozenset[int]
    stats: TagCornerFactorData | None = None
    owned: tuple[int, ...] = ()
    owned_values: gtsam.Values | None = None
    backend: str = "fused"

    @property
    def factor(self) -> gtsam.NonlinearFactor:
        """The handle: the first factor."""
        return self.factors[0]

    @property
    def constrained_keys(self) -> frozenset[int]:
        """The keys beyond the owned ones (what the measurement constrains in the window)."""
        return self.keys - frozenset(self.owned) if self.owned else self.keys


@dataclass
class ReprojectionStats:
    """Running sums of squared pixel errors of corners (inliers and all)."""

    sum_sq: float = 0.0
    n: int = 0
    n_outliers: int = 0

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(self.sum_sq / self.n)) if self.n else float("nan")

    def add(self, e: FloatArray, threshold_px: float) -> None:
        """Add corner error norms ``e`` (px, NaN for corners that do not project)."""
        ok = np.isfinite(e)
        self.sum_sq += float(np.sum(e[ok] ** 2))
        self.n += int(ok.sum())
        self.n_outliers += int(np.sum(e[ok] > threshold_px))


def corner_errors_px(data: TagCornerFactorData, values: gtsam.Values | None,
                     T_w_b: FloatArray | None = None) -> FloatArray:
    """Pixel error norms (N,) of a corner measurement's corners at ``values`` (NaN: not
    projecting), whichever factors implement it; with a time offset at the exposure pose
    (``values`` then needs the velocity and ``t_d``). ``T_w_b``: the pose, where the corners
    depend on it alone (``data.pixel_errors``; ``values`` may then be None)."""
    if values is None:  # only the pose is known
        if T_w_b is None:
            raise ValueError("corner_errors_px: give the values or the pose")
        values = gtsam.Values()
        values.insert(data.pose_key, gtsam.Pose3(T_w_b))
    fused = data.pixel_errors
    if fused is not None:  # constant tags and extrinsics, no time offset: the fused projection
        e = fused.at(T_w_b if T_w_b is not None else values.atPose3(data.pose_key).matrix())
        if e is not None:
            return e
    T_w_b = exposure_pose(data, values)
    compiled = data.compiled_pixel_errors
    if compiled is not None:  # estimated extrinsics or tags, a time offset: the compiled loop
        e = compiled(T_w_b, values)
        if e is not None:
            return e
    T_b_c = values.atPose3(data.extrinsic_key).matrix() if data.extrinsic_key is not None else data.T_b_c
    tags = [values.atPose3(k).matrix() if k is not None else T for T, k in zip(data.tag_T_w_t, data.tag_keys)]
    p_w = corner_points_w(data, [t if t is not None else np.eye(4) for t in tags])
    cam = camera_of(data, values)
    r, _, _, _, valid = tag_corner_residuals(data, T_w_b, T_b_c, p_w, 1.0, False, None, cam)
    e = np.sqrt(np.sum(r * r, axis=1))
    return np.where(valid, e, np.nan)
