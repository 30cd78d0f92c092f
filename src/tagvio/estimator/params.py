"""The registry of parameter blocks: every kind of variable the estimator puts in gtsam.

A :class:`ParamKind` says, for one kind of variable, everything the window, the marginalization,
the covariance code and the outputs need to know about it, so that no module tells variables
apart by their key's character:

- ``name`` and ``letter``: the kind's name and the character of its ``gtsam.Symbol`` keys;
- ``value_type``: the gtsam value (``Pose3``, ``Unit3``, ``imuBias.ConstantBias``, a numpy
  vector for gtsam's ``Vector`` values, ...), read back from ``gtsam.Values`` by ``getter``;
- the tangent chart: ``dim`` (None: the length of a vector value), :meth:`ParamKind.local` and
  :meth:`ParamKind.retract` (gtsam's ``localCoordinates``/``retract``; ``x1 - x0`` for vectors),
  ``basis_dependent`` for charts whose Jacobian depends on the linearization point (Unit3: a
  marginal prior on it is re-expressed in the current basis, :mod:`tagvio.estimator.marginal`);
- the prior: :meth:`ParamKind.prior` (gtsam's ``PriorFactor`` of the value type);
- ``role``, what marginalization does with it: ``"state"`` (leaves the window with its frame,
  marginalized into a prior on what remains), ``"static"`` (stays in the window for the whole
  run: extrinsics, tags, gravity, time offset, intrinsics), ``"landmark"`` (eliminated first,
  leaves by the map point model's policy);
- outputs: ``output`` names the block in ``summary.json``/``calibration.yaml``, and
  :meth:`ParamKind.to_array` gives the value as numpy (a 4x4 matrix, a vector, ...).

:data:`PARAMS` holds the kinds of the estimator. Adding a kind is one :class:`ParamKind` in that
tuple (plus the factors that use it); :meth:`ParamRegistry.with_kind` extends a registry without
changing it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError

__all__ = [
    "BIAS",
    "CORNER_POINT",
    "EXTRINSIC",
    "GRAVITY_DIRECTION",
    "INTRINSICS",
    "MAP_POINT",
    "PARAMS",
    "POSE",
    "TAG_POSE",
    "TIME_OFFSET_KIND",
    "VELOCITY",
    "ParamKind",
    "ParamRegistry",
    "Role",
    "key_index",
    "key_letter",
]

FloatArray = NDArray[np.float64]
Role = Literal["state", "static", "landmark"]

_CHR_SHIFT = 56  # gtsam.Symbol: the character in the key's top 8 bits, the index below
_INDEX_MASK = (1 << _CHR_SHIFT) - 1
# subset() copies and erases where the values hold at most this many variables per wanted one
# (plus the slack), else inserts the wanted ones (a window's subsets: 261 -> 20 us for 8 of 44)
_COPY_FACTOR = 16
_COPY_SLACK = 32


def key_letter(key: int) -> str:
    """The character of a ``gtsam.Symbol`` key."""
    return chr((int(key) >> _CHR_SHIFT) & 0xFF)


def key_index(key: int) -> int:
    """The index of a ``gtsam.Symbol`` key."""
    return int(key) & _INDEX_MASK


def _vec(v: Any) -> FloatArray:
    return np.asarray(v, dtype=np.float64).reshape(-1)


@dataclass(frozen=True)
class ParamKind:
    """One kind of parameter block (module docstring)."""

    name: str
    letter: str
    value_type: type
    getter: str  # gtsam.Values method reading the value: "atPose3", "atVector", ...
    dim: int | None  # tangent dimension; None: a vector value's own length
    role: Role
    output: str
    prior_factor: str  # gtsam class of the prior on the value: "PriorFactorPose3", ...
    to_array: Callable[[Any], FloatArray]
    basis_dependent: bool = False
    euclidean: bool = False  # the chart is x1 - x0 (Point3, vectors)
    doc: str = ""

    def __post_init__(self) -> None:
        if len(self.letter) != 1:
            raise ValueError(f"parameter kind {self.name!r}: the key letter must be one character")

    def key(self, index: int = 0) -> int:
        """The gtsam key of block ``index`` of this kind."""
        return int(gtsam.symbol(self.letter, int(index)))

    def owns(self, key: int) -> bool:
        return key_letter(key) == self.letter

    def read(self, values: gtsam.Values, key: int) -> Any:
        """The value of ``key`` in ``values`` (gtsam type; a numpy array for vectors and points)."""
        return getattr(values, self.getter)(int(key))

    def read_array(self, values: gtsam.Values, key: int) -> FloatArray:
        """The value of ``key`` as numpy (:attr:`to_array`), e.g. for outputs and host copies."""
        return self.to_array(self.read(values, key))

    def tangent_dim(self, value: Any) -> int:
        return int(self.dim) if self.dim is not None else int(_vec(value).shape[0])

    def local(self, at: Any, value: Any) -> FloatArray:
        """Local coordinates of ``value`` in the chart at ``at`` (gtsam's ``localCoordinates``)."""
        if self.euclidean:
            return _vec(value) - _vec(at)
        return _vec(at.localCoordinates(value))

    def retract(self, at: Any, delta: FloatArray) -> Any:
        """``at`` moved by ``delta`` in its chart (gtsam's ``retract``)."""
        if self.euclidean:
            return _vec(at) + _vec(delta)
        return at.retract(_vec(delta))

    def prior(self, key: int, value: Any, noise: gtsam.noiseModel.Base) -> gtsam.NonlinearFactor:
        """gtsam's prior factor on ``key`` around ``value``."""
        cls = getattr(gtsam, self.prior_factor)
        v = _vec(value) if self.euclidean else value
        return cls(int(key), v, noise)


POSE = ParamKind("pose", "x", gtsam.Pose3, "atPose3", 6, "state", "trajectory", "PriorFactorPose3",
                 lambda v: np.asarray(v.matrix()), doc="T_w_b of a frame of the window")
VELOCITY = ParamKind("velocity", "v", np.ndarray, "atVector", 3, "state", "velocity", "PriorFactorVector",
                     _vec, euclidean=True, doc="v_w_b (m/s) of a frame")
BIAS = ParamKind("bias", "b", gtsam.imuBias.ConstantBias, "atConstantBias", 6, "state", "bias",
                 "PriorFactorConstantBias", lambda v: np.r_[_vec(v.accelerometer()), _vec(v.gyroscope())],
                 doc="IMU biases of a frame (gtsam order: accelerometer, gyroscope)")
EXTRINSIC = ParamKind("extrinsic", "e", gtsam.Pose3, "atPose3", 6, "static", "T_b_c", "PriorFactorPose3",
                      lambda v: np.asarray(v.matrix()), doc="T_b_c of camera k (index: the rig's order)")
TAG_POSE = ParamKind("tag_pose", "t", gtsam.Pose3, "atPose3", 6, "static", "T_w_t", "PriorFactorPose3",
                     lambda v: np.asarray(v.matrix()), doc="T_w_t of a tag estimated online")
GRAVITY_DIRECTION = ParamKind("gravity", "g", gtsam.Unit3, "atUnit3", 2, "static", "gravity",
                              "PriorFactorUnit3", lambda v: _vec(v.point3()), basis_dependent=True,
                              doc="direction of gravity in w")
TIME_OFFSET_KIND = ParamKind("time_offset", "d", np.ndarray, "atVector", 1, "static", "time_offset_s",
                             "PriorFactorVector", _vec, euclidean=True,
                             doc="camera-IMU time offset t_d (s), t_imu = t_cam + t_d")
MAP_POINT = ParamKind("map_point", "l", np.ndarray, "atPoint3", 3, "landmark", "landmarks_w",
                      "PriorFactorPoint3", _vec, euclidean=True, doc="p_w of a map point")
CORNER_POINT = ParamKind("corner_point", "c", np.ndarray, "atPoint3", 3, "landmark", "corner_points_w",
                         "PriorFactorPoint3", _vec, euclidean=True,
                         doc="p_w of a known tag corner of one built-in corner factor (held by a "
                             "tight prior; tagvio.estimator.corner_builtin)")
INTRINSICS = ParamKind("intrinsics", "k", np.ndarray, "atVector", None, "static", "intrinsics",
                       "PriorFactorVector", _vec, euclidean=True,
                       doc="camera k's (fx, fy, cx, cy, distortion...) (tagvio.estimator.intrinsics)")


class ParamRegistry:
    """The parameter kinds by key letter and by name (immutable)."""

    def __init__(self, kinds: Iterable[ParamKind]) -> None:
        self._by_letter: dict[str, ParamKind] = {}
        self._by_name: dict[str, ParamKind] = {}
        for k in kinds:
            if k.letter in self._by_letter or k.name in self._by_name:
                raise ValueError(f"parameter kind {k.name!r} ({k.letter!r}): letter or name already taken")
            self._by_letter[k.letter] = k
            self._by_name[k.name] = k
        # the role by the key's top byte: elimination_ordering runs at every solver step
        self._role_by_code: dict[int, Role] = {ord(k.letter): k.role for k in self._by_letter.values()}
        self._landmark_codes = frozenset(c for c, r in self._role_by_code.items() if r == "landmark")
        self._state_codes = frozenset(c for c, r in self._role_by_code.items() if r == "state")
        self._getter_by_code = {ord(k.letter): k.getter for k in self._by_letter.values()}

    def with_kind(self, kind: ParamKind) -> ParamRegistry:
        """A registry with ``kind`` added."""
        return ParamRegistry([*self._by_letter.values(), kind])

    def __iter__(self) -> Iterator[ParamKind]:
        return iter(self._by_letter.values())

    def __getitem__(self, name: str) -> ParamKind:
        return self._by_name[name]

    def get(self, key: int) -> ParamKind | None:
        """The kind of ``key``, None for a key of no registered kind."""
        return self._by_letter.get(key_letter(key))

    def of(self, key: int) -> ParamKind:
        """The kind of ``key``; an :class:`EstimatorError` for a key of no registered kind."""
        kind = self._by_letter.get(key_letter(key))
        if kind is None:
            raise EstimatorError(f"variable {gtsam.DefaultKeyFormatter(int(key))}: no parameter kind "
                                 f"has the key letter {key_letter(key)!r}")
        return kind

    def role(self, key: int) -> Role | None:
        """What marginalization does with ``key`` (None for a key of no registered kind)."""
        return self._role_by_code.get(int(key) >> _CHR_SHIFT)

    def subset(self, values: gtsam.Values, keys: Iterable[int]) -> gtsam.Values:
        """A copy of ``values`` restricted to ``keys`` (a key not present: an :class:`EstimatorError`;
        a key of no registered kind is copied through gtsam's generic ``Values.insert``)."""
        keys = [int(k) for k in keys]
        if values.size() <= _COPY_FACTOR * len(keys) + _COPY_SLACK:
            # a copy without the other keys: gtsam's C++ copy and erase take ~0.5 us a variable,
            # an insert from Python 13-32 us (pybind11 tries Values.insert's overloads in turn)
            out = gtsam.Values(values)
            wanted = set(keys)
            for j in out.keys():
                if j not in wanted:
                    out.erase(j)
            if out.size() != len(wanted):
                missing = min(wanted - set(out.keys()))
                raise EstimatorError(f"variable {gtsam.DefaultKeyFormatter(missing)}: not in the values")
            return out
        out = gtsam.Values()
        by_code = self._getter_by_code
        for k in keys:
            if not values.exists(k):
                raise EstimatorError(f"variable {gtsam.DefaultKeyFormatter(k)}: not in the values")
            getter = by_code.get(int(k) >> _CHR_SHIFT)
            if getter is None:
                one = gtsam.Values(values)
                for j in list(one.keys()):
                    if j != k:
                        one.erase(j)
                out.insert(one)
            else:
                out.insert(k, getattr(values, getter)(k))
        return out

    def chart(self, key: int, lin: gtsam.Values) -> tuple[int, Callable[[gtsam.Values], FloatArray], bool]:
        """``(dimension, values -> local coordinates at the linearization point, basis dependent)``
        of variable ``key`` linearized at ``lin``."""
        kind = self.of(key)
        x0 = kind.read(lin, key)
        return kind.tangent_dim(x0), lambda v: kind.local(x0, kind.read(v, key)), kind.basis_dependent

    def elimination_ordering(self, keys: Iterable[int]) -> list[int]:
        """Landmarks first, then states newest first, then the static parameters and any other key
        (see :func:`tagvio.estimator.keys.elimination_ordering`)."""
        lms: list[int] = []
        states: list[int] = []
        rest: list[int] = []
        lm_codes, state_codes = self._landmark_codes, self._state_codes
        for k in keys:
            c = k >> _CHR_SHIFT
            if c in lm_codes:
                lms.append(k)
            elif c in state_codes:
                states.append(k)
            else:
                rest.append(k)
        states.sort(key=lambda k: (-(k & _INDEX_MASK), k))
        return lms + states + rest


#: The estimator's parameter kinds.
PARAMS = ParamRegistry(
    (POSE, VELOCITY, BIAS, EXTRINSIC, TAG_POSE, GRAVITY_DIRECTION, TIME_OFFSET_KIND, MAP_POINT, INTRINSICS,
     CORNER_POINT)
)
