"""The start from nothing: intrinsics, target poses and camera-camera poses from the views alone.

1. Intrinsics per camera: OpenCV's ``calibrateCamera`` (Zhang's method: the intrinsics from the
   target's homographies, then its own refinement) on at most ``MAX_INIT_VIEWS`` views spread over
   the recording, with nothing but the image size given (focal length = width, principal point
   at the centre), first with the principal point held there, then free (from Zhang's closed
   form directly the distortion fit ended in a wrong minimum on EuRoC's cam1 views). The
   radial-tangential model is fitted with ``k3`` fixed at 0 (Kalibr's four coefficients); the
   equidistant model starts from
   the same focal length and principal point with zero coefficients (the bundle adjustment fits
   them); ``none`` has no coefficients.
2. The target's pose in every view: PnP (IPPE, then refined) with those intrinsics.
3. Camera-camera poses ``T_ci_c0`` from the views at the same stamp, as the estimator finds an
   unknown camera's pose (:func:`tagvio.estimator.extrinsic_init.agreeing` /
   :func:`~tagvio.estimator.extrinsic_init.mean_pose`: the samples that agree with their medoid,
   averaged).
4. A frame only another camera saw gets ``T_c0_t = T_c0_ci T_ci_t``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.calibration.views import TargetView
from tagvio.errors import EstimatorError
from tagvio.estimator.extrinsic_init import agreeing, mean_pose
from tagvio.geometry.camera import Distortion, PinholeCamera
from tagvio.geometry.lie import se3_from_rt, so3_exp

__all__ = [
    "MAX_INIT_VIEWS",
    "MAX_POSE_SAMPLES",
    "MIN_VIEWS",
    "CameraStart",
    "initial_intrinsics",
    "relative_pose",
    "start_cameras",
    "view_pose",
]

FloatArray = NDArray[np.float64]

MAX_INIT_VIEWS = 40  # views given to calibrateCamera (its cost grows with the cube of their number)
MAX_POSE_SAMPLES = 60  # simultaneous views averaged into a camera-camera start
MIN_VIEWS = 4  # fewest views of a camera to calibrate its intrinsics


@dataclass(frozen=True)
class CameraStart:
    """The start of the bundle adjustment: ``cameras``, ``T_c_c0``, ``T_c0_t`` (t_ns -> (4, 4)),
    ``views`` (the views with a pose), ``init_rms_px`` (calibrateCamera's RMS per camera)."""

    cameras: dict[str, PinholeCamera]
    T_c_c0: dict[str, FloatArray]
    T_c0_t: dict[int, FloatArray]
    views: dict[str, list[TargetView]]
    init_rms_px: dict[str, float]


def _spread(views: list[TargetView], n: int) -> list[TargetView]:
    """At most ``n`` views, evenly spread over the list, preferring views with more corners."""
    if len(views) <= n:
        return views
    chunks = np.array_split(np.arange(len(views)), n)
    return [views[int(max(ch, key=lambda i: len(views[i].uv)))] for ch in chunks if len(ch)]


def initial_intrinsics(
    views: list[TargetView], width: int, height: int, distortion: Distortion, camera: str
) -> tuple[PinholeCamera, float]:
    """Intrinsics from the views with only the image size known: (camera, calibrateCamera's RMS px)."""
    import cv2

    if len(views) < MIN_VIEWS:
        raise EstimatorError(
            f"camera {camera}: the target is seen in {len(views)} frames; calibrating "
            f"its intrinsics needs at least {MIN_VIEWS} (record the target from more "
            "viewpoints)"
        )
    use = _spread(views, MAX_INIT_VIEWS)
    obj = [np.ascontiguousarray(v.P_t, dtype=np.float32) for v in use]
    img = [np.ascontiguousarray(v.uv.reshape(-1, 1, 2), dtype=np.float32) for v in use]
    size = (int(width), int(height))
    # the only guess: the image size (focal length its width, principal point its centre)
    K0 = np.array(
        [[float(width), 0.0, 0.5 * width - 0.5], [0.0, float(width), 0.5 * height - 0.5], [0, 0, 1.0]]
    )
    fixed = (
        cv2.CALIB_FIX_K3
        if distortion == "radtan"
        else cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    )
    guess = cv2.CALIB_USE_INTRINSIC_GUESS
    try:
        # first with the principal point held at the centre (from the homographies' closed form
        # alone the distortion fit can run off to a wrong minimum, as it did on EuRoC's cam1
        # views), then everything
        _, K, dist, _, _ = cv2.calibrateCamera(
            obj, img, size, K0, np.zeros(5), flags=fixed | guess | cv2.CALIB_FIX_PRINCIPAL_POINT
        )
        rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, K, dist, flags=fixed | guess)
    except cv2.error as exc:
        raise EstimatorError(
            f"camera {camera}: OpenCV's calibrateCamera found no start from {len(use)} "
            f"views ({str(exc).strip()[-200:]}); check --target (tag size and spacing) and "
            "the image size"
        ) from None
    d = np.asarray(dist, dtype=np.float64).ravel()
    coeffs: tuple[float, ...] = {"radtan": tuple(d[:4]), "equidistant": (0.0, 0.0, 0.0, 0.0), "none": ()}[
        distortion
    ]
    cam = PinholeCamera(
        int(width),
        int(height),
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        distortion,
        coeffs,
    )
    return cam, float(rms)


def view_pose(camera: PinholeCamera, view: TargetView, xn: FloatArray | None = None) -> FloatArray | None:
    """``T_c_t`` of one view by PnP (IPPE on the normalized corners, then refined); None if it fails.
    ``xn``: the view's corners undistorted already (``camera.undistort(view.uv)``)."""
    import cv2

    xn = camera.undistort(view.uv) if xn is None else xn
    ok = np.all(np.isfinite(xn), axis=1)
    if int(ok.sum()) < 4:
        return None
    P = np.ascontiguousarray(view.P_t[ok], dtype=np.float64)
    x = np.ascontiguousarray(xn[ok].reshape(-1, 1, 2), dtype=np.float64)
    try:
        good, rvec, tvec = cv2.solvePnP(P, x, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
        if not good:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(P, x, np.eye(3), None, rvec, tvec)
    except cv2.error:
        return None
    T = se3_from_rt(
        so3_exp(np.asarray(rvec, dtype=np.float64).ravel()), np.asarray(tvec, dtype=np.float64).ravel()
    )
    return T if np.all(np.isfinite(T)) and T[2, 3] > 0 else None


def relative_pose(samples: list[FloatArray]) -> FloatArray:
    """One pose from samples of it: the mean of those agreeing with their medoid (at least three),
    else of all; at most ``MAX_POSE_SAMPLES`` samples, spread evenly (the medoid is quadratic)."""
    if len(samples) > MAX_POSE_SAMPLES:
        samples = [samples[int(i)] for i in np.linspace(0, len(samples) - 1, MAX_POSE_SAMPLES)]
    good = agreeing(samples) if len(samples) > 2 else samples
    return mean_pose(good if len(good) >= min(3, len(samples)) else samples)


def start_cameras(
    views: dict[str, list[TargetView]],
    sizes: dict[str, tuple[int, int]],
    models: dict[str, Distortion],
    counts: Counter[str] | None = None,
    given: dict[str, PinholeCamera] | None = None,
) -> CameraStart:
    """The whole start. ``views``' first camera is the reference; ``given``: intrinsics to start
    from instead of ``calibrateCamera`` (a guess from the calibration files)."""
    counts = counts if counts is not None else Counter()
    names = list(views)
    cams: dict[str, PinholeCamera] = {}
    rms: dict[str, float] = {}
    for c in names:
        if given and c in given:
            cams[c], rms[c] = given[c], float("nan")
        else:
            cams[c], rms[c] = initial_intrinsics(views[c], *sizes[c], models[c], c)
    T_c_t: dict[str, dict[int, FloatArray]] = {}
    kept: dict[str, list[TargetView]] = {}
    for c in names:
        T_c_t[c], kept[c] = {}, []
        # every view's corners undistorted in one call (per point the same numbers: the inversion
        # iterates each point on its own; 2,400 calls took 2.2 s on a 60 s stereo recording)
        xn_all = cams[c].undistort(np.concatenate([v.uv for v in views[c]])) if views[c] else np.zeros((0, 2))
        ends = np.cumsum([len(v.uv) for v in views[c]])
        for v, end in zip(views[c], ends):
            T = view_pose(cams[c], v, xn_all[end - len(v.uv):end])
            if T is None:
                counts["views_pnp_failed"] += 1
                continue
            T_c_t[c][v.t_ns] = T
            kept[c].append(v)
    ref = names[0]
    T_c_c0: dict[str, FloatArray] = {ref: np.eye(4)}
    for c in names[1:]:
        both = sorted(set(T_c_t[c]) & set(T_c_t[ref]))
        if not both:
            raise EstimatorError(
                f"cameras {ref} and {c} never see the target at the same time stamp: "
                "their relative pose needs simultaneous views (check that the cameras are "
                "synchronized and overlap, or calibrate them one at a time with --cameras)"
            )
        T_c_c0[c] = relative_pose([T_c_t[c][t] @ np.linalg.inv(T_c_t[ref][t]) for t in both])
    T_c0_t: dict[int, FloatArray] = dict(T_c_t[ref])
    for c in names[1:]:
        for t, T in T_c_t[c].items():
            if t not in T_c0_t:
                T_c0_t[t] = np.linalg.inv(T_c_c0[c]) @ T
    return CameraStart(cams, T_c_c0, T_c0_t, kept, rms)
