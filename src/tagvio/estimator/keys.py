"""gtsam keys of the estimator's variables.

States (one per frame in the window, index i counts frames since the start of the run):
``X(i)`` Pose3 ``T_w_b``, ``V(i)`` velocity ``v_w_b`` (3,), ``B(i)`` ``imuBias.ConstantBias``.
Static parameters: ``E(k)`` Pose3 ``T_b_c`` of camera k (estimated extrinsics), ``T(j)`` Pose3
``T_w_t`` of the j-th tag estimated online, ``G`` Unit3 direction of gravity in w, ``D``
Vector1 camera-IMU time offset ``t_d`` (s; one shared by the cameras).
"""

from __future__ import annotations

import gtsam
import numpy as np

from tagvio.estimator.types import State

__all__ = [
    "GRAVITY",
    "TIME_OFFSET",
    "B",
    "E",
    "T",
    "V",
    "X",
    "elimination_ordering",
    "imu_state_from_values",
    "is_state_key",
    "state_index",
]


def X(i: int) -> int:
    return int(gtsam.symbol("x", i))


def V(i: int) -> int:
    return int(gtsam.symbol("v", i))


def B(i: int) -> int:
    return int(gtsam.symbol("b", i))


def E(k: int) -> int:
    return int(gtsam.symbol("e", k))


def T(j: int) -> int:
    return int(gtsam.symbol("t", j))


GRAVITY = int(gtsam.symbol("g", 0))
TIME_OFFSET = int(gtsam.symbol("d", 0))


_CHR_SHIFT = 56  # gtsam.Symbol: the character in the key's top 8 bits, the index below
_INDEX_MASK = (1 << _CHR_SHIFT) - 1
_LANDMARK = ord("l")
_STATE = frozenset(map(ord, "xvb"))


def state_index(key: int) -> int:
    """The state index i of ``X(i)``, ``V(i)`` or ``B(i)``."""
    return int(key) & _INDEX_MASK


def is_state_key(key: int) -> bool:
    return (int(key) >> _CHR_SHIFT) in _STATE


def elimination_ordering(keys: list[int]) -> list[int]:
    """The window's elimination order: landmarks (``l``) first, then the states newest first,
    then the static parameters (extrinsics, tags, gravity, time offset, any other key).

    Each landmark is a leaf of the elimination tree (its Schur complement onto the states that
    see it), the static parameters, linked to every state, stay in the root. Measured on the
    ``tags+vo`` window (~190 variables, ~1,500 factors; best of 3, docs/estimator.md, Solver):
    3.1 ms for the multifrontal Cholesky against 4.1 ms with gtsam's default (COLAMD computed at
    each call, 0.5-0.7 ms of it), 3.4 ms with the COLAMD order given; the states oldest first
    instead cost 5.0 ms (fill-in along the chain)."""
    lms: list[int] = []
    states: list[int] = []
    rest: list[int] = []
    for k in keys:
        c = k >> _CHR_SHIFT
        if c == _LANDMARK:
            lms.append(k)
        elif c in _STATE:
            states.append(k)
        else:
            rest.append(k)
    states.sort(key=lambda k: (-(k & _INDEX_MASK), k))
    return lms + states + rest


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
