"""Tag corners through gtsam's built-in C++ projection factors, and the switch between them and
the fused Python factor (:mod:`tagvio.estimator.tag_factor`).

Where a corner's world point is known (its tag's pose is a constant of the map), the camera's
intrinsics are fixed and no time offset is estimated, the corner is gtsam's
``GenericProjectionFactorCal3_S2`` / ``Cal3DS2`` / ``Cal3Fisheye`` (the camera model one-to-one,
:func:`tagvio.geometry.gtsam_adapter.calibration_from_camera`) on the state's pose with
``body_P_sensor = T_b_c`` (fixed extrinsics), or ``gtsam_unstable``'s ``ProjectionFactorPPP*``
on (pose, extrinsic, point) where the extrinsics are estimated. gtsam's wrapper has no
projection factor on a pose alone, so the known point is a variable
(:data:`~tagvio.estimator.params.CORNER_POINT`) held by a prior of :data:`POINT_SIGMA_M` and
owned by the measurement (:class:`~tagvio.estimator.factor_seam.MeasurementFactors`): it enters
and leaves the window with its factor. Robust weights: ``noiseModel.Robust`` with gtsam's Huber
on each corner's 2-vector, the same cost ``rho(|r|)`` and IRLS weights as the fused factor's
per-corner Huber. A corner behind the camera costs gtsam's constant ``2 fx`` residual (zero
Jacobian) where the fused factor drops it: the same step, another constant.

Measured (docs/estimator.md, Factors): per Gauss-Newton iteration the built-ins linearize
faster but their point variables cost more in elimination than the fused factor's whole
callback; ``estimator.corner_factors`` keeps the fused factor by default.
"""

from __future__ import annotations

import itertools
import math

import gtsam
import numpy as np

from tagvio.estimator.config import CORNER_FACTORS
from tagvio.estimator.factor_seam import MeasurementFactors
from tagvio.estimator.params import CORNER_POINT
from tagvio.estimator.tag_factor import TagCornerFactorData, corner_points_w, make_tag_corner_factor
from tagvio.geometry.gtsam_adapter import calibration_from_camera, has_calibration

__all__ = [
    "CORNER_FACTORS",
    "POINT_SIGMA_M",
    "builtin_blocker",
    "builtin_corner_factors",
    "fused_equivalent",
    "make_corner_factors",
]

#: the prior holding a known corner point (m): its effect on the pose step is (J_p^T J_p) s^2,
#: ~1e-12 relative at 1 px and 1 m; tight enough that both backends' solutions agree to 1e-9
POINT_SIGMA_M = 1e-8

_POINT_INDEX = itertools.count()  # corner point keys, unique in the process (and so in a run's history)
_FACTOR_OF = {
    gtsam.Cal3_S2: gtsam.GenericProjectionFactorCal3_S2,
    gtsam.Cal3DS2: gtsam.GenericProjectionFactorCal3DS2,
    gtsam.Cal3Fisheye: gtsam.GenericProjectionFactorCal3Fisheye,
}


def builtin_blocker(data: TagCornerFactorData) -> str | None:
    """Why the corners of ``data`` need the fused Python factor, or None where the built-in
    projection factors express them."""
    if data.time_offset is not None:
        return "the camera-IMU time offset is estimated"
    if data.intrinsics_key is not None:
        return "the intrinsics are estimated"
    if any(T is None for T in data.tag_T_w_t):
        return "a tag pose is estimated"
    if not has_calibration(data.camera):
        return "radtan with k3 (gtsam's Cal3DS2 has no k3)"
    return None


def builtin_corner_factors(data: TagCornerFactorData, sigma_px: float, huber_k: float) -> MeasurementFactors:
    """One built-in projection factor per corner, on the pose and the corner's owned point
    variable, then the points' priors (raises ``ValueError`` where :func:`builtin_blocker`
    names a reason)."""
    why = builtin_blocker(data)
    if why is not None:
        raise ValueError(f"built-in corner factors do not apply: {why}")
    tags = [T for T in data.tag_T_w_t if T is not None]
    p_w = corner_points_w(data, tags)
    cal = calibration_from_camera(data.camera)
    noise: gtsam.noiseModel.Base = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma_px))
    if math.isfinite(huber_k):
        huber = gtsam.noiseModel.mEstimator.Huber.Create(float(huber_k))
        noise = gtsam.noiseModel.Robust.Create(huber, noise)
    point_noise = gtsam.noiseModel.Isotropic.Sigma(3, POINT_SIGMA_M)
    body = gtsam.Pose3(np.asarray(data.T_b_c, dtype=np.float64))
    pose = int(data.pose_key)
    keys = [CORNER_POINT.key(next(_POINT_INDEX)) for _ in range(data.n_corners)]
    values = gtsam.Values()
    factors: list[gtsam.NonlinearFactor] = []
    priors: list[gtsam.NonlinearFactor] = []
    ext = data.extrinsic_key
    if ext is None:
        make = _FACTOR_OF[type(cal)]
    else:  # the extrinsics a variable: projection through pose.compose(transform)
        import gtsam_unstable

        make_ppp = getattr(gtsam_unstable, "ProjectionFactorPPP" + type(cal).__name__)
    for k, (uv, p) in enumerate(zip(data.uv, p_w)):
        values.insert(keys[k], p)
        if ext is None:
            factors.append(make(uv, noise, pose, keys[k], cal, body))
        else:
            factors.append(make_ppp(uv, noise, pose, int(ext), keys[k], cal))
        priors.append(gtsam.PriorFactorPoint3(keys[k], p, point_noise))
    own = [pose, *keys] if ext is None else [pose, int(ext), *keys]
    return MeasurementFactors(tuple(factors + priors), frozenset(own), data, tuple(keys), values,
                              backend="builtin")


def make_corner_factors(data: TagCornerFactorData, sigma_px: float, huber_k: float,
                        backend: str = "fused") -> MeasurementFactors:
    """The factors of one image's corners: built-in ones where ``backend`` is ``builtin`` and
    they apply (:func:`builtin_blocker`), else the fused Python factor."""
    if backend not in CORNER_FACTORS:
        raise ValueError(f"corner factor backend must be one of {CORNER_FACTORS}, got {backend!r}")
    if backend == "builtin" and builtin_blocker(data) is None:
        return builtin_corner_factors(data, sigma_px, huber_k)
    f = make_tag_corner_factor(data, sigma_px, huber_k)
    return MeasurementFactors((f,), frozenset(int(k) for k in f.keys()), data)


def fused_equivalent(m: MeasurementFactors, sigma_px: float, huber_k: float) -> MeasurementFactors:
    """``m`` as the fused factor (the same cost, no owned variables): what the full batch's
    history keeps of a built-in measurement (its thousands of point variables would only slow
    the batch's elimination)."""
    if not m.owned or m.stats is None:
        return m
    return make_corner_factors(m.stats, sigma_px, huber_k, "fused")
