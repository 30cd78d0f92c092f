"""The ``condition`` landmark policy's step: observations of a leaving state folded into each
landmark's own Gaussian prior, with that state held at its estimate.

For observation ``i`` of landmark ``j`` from camera pose ``T_w_c`` (the leaving state's pose and
the camera's extrinsics at their estimates), the whitened reprojection error
``e_i = (pi(R_c_w (p_j - t_w_c)) - uv_i) / sigma`` is linearized in ``p_j`` at its estimate
``p0_j``: ``J_i = d e_i / d p_j`` (the camera model's analytic Jacobian times ``R_c_w``). With
gtsam's Huber weight ``w_i`` (1 inside ``k`` sigmas, ``k / |e_i|`` beyond) and the scale ``s``
(``(vo_pixel_sigma_px / vo_conditioned_sigma_px)^2``) the landmark's information and
information vector grow by ``s w_i J_i^T J_i`` and ``s w_i J_i^T (J_i p0_j - e_i)``: the
Gauss-Newton normal equations of the observation alone, the terms of ``p_j`` only. The new prior
is ``N(info^-1 vec, info^-1)``. Vectorized over all observations of a step (one call of the
camera model per camera); tested against gtsam's linearization of the projection factors.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.geometry.camera import PinholeCamera

__all__ = ["condition_priors"]

FloatArray = NDArray[np.float64]


def condition_priors(
    prior_info: FloatArray,
    prior_mean: FloatArray,
    p0: FloatArray,
    lm_index: ArrayLike,
    camera: ArrayLike,
    uv: ArrayLike,
    T_w_c: Mapping[str, FloatArray],
    cameras: Mapping[str, PinholeCamera],
    sigma_px: float,
    huber_k: float,
    scale: float,
) -> tuple[FloatArray, FloatArray]:
    """New priors (information (L, 3, 3), mean (L, 3)) of L landmarks with priors ``prior_info``
    / ``prior_mean`` and estimates ``p0`` (L, 3), given N observations: landmark index
    ``lm_index`` (N,), camera name ``camera`` (N,), pixel ``uv`` (N, 2), seen from the poses
    ``T_w_c`` (per camera, (4, 4)); module docstring."""
    lm_index = np.asarray(lm_index, dtype=np.int64).reshape(-1)
    camera = np.asarray(camera, dtype=str).reshape(-1)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    info = np.array(prior_info, dtype=np.float64, copy=True)
    vec = np.einsum("nij,nj->ni", info, prior_mean)
    for cam in sorted(set(camera.tolist())):
        m = camera == cam
        idx = lm_index[m]
        T = T_w_c[cam]
        p_c = (p0[idx] - T[:3, 3]) @ T[:3, :3]
        uv_hat, J, valid = cameras[cam].project_with_jacobian(p_c)
        e = (uv_hat - uv[m]) / sigma_px
        en = np.linalg.norm(e, axis=1)
        w = np.where(en > huber_k, huber_k / np.maximum(en, 1e-12), 1.0) * valid * scale
        Jw = np.einsum("nij,kj->nik", J, T[:3, :3]) / sigma_px  # d e / d p_w (N, 2, 3)
        Jw[~valid] = 0.0
        e[~valid] = 0.0
        np.add.at(info, idx, w[:, None, None] * np.einsum("nki,nkj->nij", Jw, Jw))
        lin = np.einsum("nij,nj->ni", Jw, p0[idx]) - e
        np.add.at(vec, idx, w[:, None] * np.einsum("nki,nk->ni", Jw, lin))
    info = 0.5 * (info + np.transpose(info, (0, 2, 1)))
    mean = np.linalg.solve(info, vec[:, :, None])[:, :, 0]
    return info, mean
