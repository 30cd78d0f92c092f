"""Projection of world points through a posed camera, with the Jacobians in the camera's pose,
the point and the intrinsics: what a reprojection factor needs from
:class:`~tagvio.geometry.camera.PinholeCamera`.

``T_w_c`` (4, 4) is the camera's pose in the world (``p_w = T_w_c p_c``), perturbed on the right,
``T_w_c Exp(xi)`` with ``xi = [omega, v]`` (gtsam's Pose3 chart, tagvio.geometry.lie). With
``p_c = R_w_c^T (p_w - t_w_c)`` and ``J = d uv / d p_c``:

- ``d uv / d xi = J [[p_c]x, -I]``,
- ``d uv / d p_w = J R_w_c^T``,
- ``d uv / d params`` the camera's intrinsics Jacobian (:meth:`PinholeCamera.project_with_jacobians`).

Equal to gtsam's ``PinholeCamera*.project`` Jacobians (tests/geometry/test_gtsam_adapter.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.geometry.camera import PinholeCamera

__all__ = ["Projection", "project_points"]

FloatArray = NDArray[np.float64]


class Projection(NamedTuple):
    """Pixels (N, 2), ``valid`` (N,) as :meth:`PinholeCamera.project`, and the Jacobians in the
    pose (N, 2, 6), the world point (N, 2, 3) and the intrinsics (N, 2, 4 + k)."""

    uv: FloatArray
    valid: NDArray[np.bool_]
    J_pose: FloatArray
    J_point: FloatArray
    J_params: FloatArray


def project_points(camera: PinholeCamera, T_w_c: ArrayLike, p_w: ArrayLike) -> Projection:
    """Project world points ``p_w`` (N, 3) through ``camera`` at pose ``T_w_c`` (module docstring)."""
    T = np.asarray(T_w_c, dtype=np.float64)
    if T.shape != (4, 4):
        raise GeometryError(f"project_points: T_w_c must have shape (4, 4), got {T.shape}")
    P = np.asarray(p_w, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise GeometryError(f"project_points: p_w must have shape (N, 3), got {P.shape}")
    R = T[:3, :3]
    p_c = (P - T[:3, 3]) @ R
    uv, J, J_params, valid = camera.project_with_jacobians(p_c)
    J_pose = np.empty((P.shape[0], 2, 6))
    a0, a1, a2 = J[:, :, 0], J[:, :, 1], J[:, :, 2]
    q0, q1, q2 = p_c[:, 0:1], p_c[:, 1:2], p_c[:, 2:3]
    J_pose[:, :, 0] = a1 * q2 - a2 * q1  # rows of J [p_c]x: (row x p_c)
    J_pose[:, :, 1] = a2 * q0 - a0 * q2
    J_pose[:, :, 2] = a0 * q1 - a1 * q0
    J_pose[:, :, 3:] = -J
    return Projection(uv, valid, J_pose, J @ R.T, J_params)
