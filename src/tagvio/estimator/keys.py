"""gtsam keys of the estimator's variables.

States (one per frame in the window, index i counts frames since the start of the run):
``X(i)`` Pose3 ``T_w_b``, ``V(i)`` velocity ``v_w_b`` (3,), ``B(i)`` ``imuBias.ConstantBias``.
Static parameters: ``E(k)`` Pose3 ``T_b_c`` of camera k (estimated extrinsics), ``T(j)`` Pose3
``T_w_t`` of the j-th tag estimated online, ``G`` Unit3 direction of gravity in w, ``D``
Vector1 camera-IMU time offset ``t_d`` (s; one shared by the cameras), ``K(k)`` Vector intrinsics
of camera k (:mod:`tagvio.estimator.intrinsics`). Map points ``L(n)`` (``landmarks.py``). Each
letter is a kind of :mod:`tagvio.estimator.params` (value type, chart, prior, marginalization).
"""

from __future__ import annotations

import gtsam
import numpy as np

from tagvio.estimator.params import (
    BIAS,
    EXTRINSIC,
    GRAVITY_DIRECTION,
    INTRINSICS,
    PARAMS,
    POSE,
    TAG_POSE,
    TIME_OFFSET_KIND,
    VELOCITY,
    key_index,
)
from tagvio.estimator.types import State

__all__ = [
    "GRAVITY",
    "TIME_OFFSET",
    "B",
    "E",
    "K",
    "T",
    "V",
    "X",
    "elimination_ordering",
    "imu_state_from_values",
    "is_state_key",
    "state_index",
]


def X(i: int) -> int:
    return POSE.key(i)


def V(i: int) -> int:
    return VELOCITY.key(i)


def B(i: int) -> int:
    return BIAS.key(i)


def E(k: int) -> int:
    return EXTRINSIC.key(k)


def T(j: int) -> int:
    return TAG_POSE.key(j)


def K(k: int) -> int:
    return INTRINSICS.key(k)


GRAVITY = GRAVITY_DIRECTION.key(0)
TIME_OFFSET = TIME_OFFSET_KIND.key(0)


def state_index(key: int) -> int:
    """The state index i of ``X(i)``, ``V(i)`` or ``B(i)``."""
    return key_index(key)


def is_state_key(key: int) -> bool:
    """Whether ``key`` is a per-frame state variable (the registry's role ``state``)."""
    return PARAMS.role(key) == "state"


def elimination_ordering(keys: list[int]) -> list[int]:
    """The window's elimination order: landmarks (``l``) first, then the states newest first,
    then the static parameters (extrinsics, tags, gravity, time offset, any other key); the roles
    come from the parameter registry (:data:`tagvio.estimator.params.PARAMS`).

    Each landmark is a leaf of the elimination tree (its Schur complement onto the states that
    see it), the static parameters, linked to every state, stay in the root. Measured on the
    ``tags+vo`` window (~190 variables, ~1,500 factors; best of 3, docs/estimator.md, Solver):
    3.1 ms for the multifrontal Cholesky against 4.1 ms with gtsam's default (COLAMD computed at
    each call, 0.5-0.7 ms of it), 3.4 ms with the COLAMD order given; the states oldest first
    instead cost 5.0 ms (fill-in along the chain)."""
    return PARAMS.elimination_ordering(keys)


def imu_state_from_values(values: gtsam.Values, i: int, t_ns: int) -> State:
    """The state ``i`` (pose, velocity, biases) at ``t_ns`` from ``values``."""
    b = values.atConstantBias(B(i))
    return State(
        t_ns,
        values.atPose3(X(i)).matrix(),
        np.asarray(values.atVector(V(i))).reshape(3),
        np.asarray(b.gyroscope()).reshape(3),
        np.asarray(b.accelerometer()).reshape(3),
    )
