"""Map tags with a prior: their pose is estimated, with a prior around the map's pose.

A tag of ``tags.yaml`` that gives ``position_sigma_m`` and ``rotation_sigma_rad`` (TagSLAM's
``position_noise`` / ``rotation_noise``) is a static variable ``T(j)`` (``T_w_t``, ``w = m``), made
at its first sighting and initialized at the map pose, with two prior factors (gtsam's C++
``PoseTranslationPrior3D`` and ``PoseRotationPrior3D``):

- position: ``e_p = p_w_t - p_map``, whitened per axis of the map frame by ``position_sigma_m``
  (its Jacobian with respect to the right perturbation ``T Exp([omega, v])`` is ``[0, R_w_t]``);
- rotation: ``e_r = Log(R_map^T R_w_t)``, per axis of the tag frame (right perturbation), whitened
  by ``rotation_sigma_rad`` (Jacobian ``[J_r^-1(e_r), 0]``).

The two errors are independent (block-diagonal information), exactly as the file states the
sigmas; a single ``PriorFactorPose3`` would whiten ``Log(T_map^-1 T)``, whose translation part is
in the tag frame and coupled to the rotation. The tag stays in the window as every static
parameter does (never marginalized; the marginalization prior links it to the states).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.io.tagmap import TagSpec

__all__ = ["FIXED_BELOW", "PriorTag", "is_practically_fixed", "tag_prior_factors"]

FloatArray = NDArray[np.float64]

#: A prior whose sigmas are all at most this (m and rad) makes its tag a constant: its estimate
#: could move by a fraction of a millimetre (TagSLAM writes 1e-4 m / 1e-5 rad for "known"),
#: while a variable costs about 10x the estimator's CPU when every tag is one (measured on the
#: simulator's 33 tags: 3.7 s against 43 s for 6 s of data; docs/estimator.md).
FIXED_BELOW = 1e-4


@dataclass(frozen=True)
class PriorTag:
    """A map tag with a prior: edge ``size``, prior pose ``T_m_t`` (4, 4), sigmas (3,) each."""

    size: float
    T_m_t: FloatArray
    position_sigma_m: FloatArray
    rotation_sigma_rad: FloatArray

    @staticmethod
    def of(spec: TagSpec) -> PriorTag:
        assert spec.position_sigma_m is not None and spec.rotation_sigma_rad is not None
        return PriorTag(
            float(spec.size),
            np.asarray(spec.T_m_t, dtype=np.float64),
            np.asarray(spec.position_sigma_m, dtype=np.float64).reshape(3),
            np.asarray(spec.rotation_sigma_rad, dtype=np.float64).reshape(3),
        )


def is_practically_fixed(spec: TagSpec) -> bool:
    """Whether a tag's prior is so tight (every sigma <= ``FIXED_BELOW``) that it is a constant."""
    if spec.position_sigma_m is None or spec.rotation_sigma_rad is None:
        return True
    return max(*spec.position_sigma_m, *spec.rotation_sigma_rad) <= FIXED_BELOW


def tag_prior_factors(key: int, prior: PriorTag) -> list[gtsam.NonlinearFactor]:
    """The position and rotation prior factors on the tag variable ``key``."""
    T0 = gtsam.Pose3(prior.T_m_t)
    return [
        gtsam.PoseTranslationPrior3D(
            key, np.asarray(prior.T_m_t[:3, 3], dtype=np.float64),
            gtsam.noiseModel.Diagonal.Sigmas(prior.position_sigma_m),
        ),
        gtsam.PoseRotationPrior3D(
            key, T0.rotation(), gtsam.noiseModel.Diagonal.Sigmas(prior.rotation_sigma_rad)
        ),
    ]
