"""Boards: tags whose poses relative to each other are known, estimated as one rigid body.

A board of unknown pose (TagSLAM's ``board`` / ``staggered_board`` bodies without a pose, a
printed AprilGrid hung somewhere) has its tags' poses in the board frame, T_board_tag, known to a
small noise. ``estimator.tag_boards`` names them::

    tag_boards:
      board_6:
        sigma_pos_m: 0.001          # each tag's noise in the board frame (position, m)
        sigma_rot_rad: 0.001        # (rotation, rad)
        tags: {6: [x, y, z, qx, qy, qz, qw], 7: [...], ...}   # T_board_tag

When the first tag of a board gets its variable (first sight, from the frame's pose), every other
tag of the board gets one too, initialized through the layout (T_w_tj = T_w_ti T_ti_tj), and a
between factor T_ti_tj ties each of them to that first tag with sigmas sqrt(2) times the board's
(the relative pose of two tags, each with the board's noise; the correlations of a star are not
kept). From then on a frame that sees any tag of the board is placed by all of them, and the
window cannot bend the board. Tags are matched by id (any family).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ConfigError
from tagvio.geometry.lie import se3_from_pos_quat_xyzw, se3_inv

if TYPE_CHECKING:
    import gtsam

__all__ = ["MIN_BOARD_SIGMA", "TagBoard", "board_of_tags", "normalize_tag_boards", "tie_factor"]

FloatArray = NDArray[np.float64]

#: m and rad: the floor of a board's tie sigmas (a noise of 0 would make the factor singular).
MIN_BOARD_SIGMA = 1e-5


@dataclass(frozen=True)
class TagBoard:
    """One board: T_board_tag per tag id and the tags' noise in the board frame."""

    name: str
    T_board_tag: Mapping[int, FloatArray]
    sigma_pos_m: float
    sigma_rot_rad: float

    def relative(self, i: int, j: int) -> FloatArray:
        """T_ti_tj: tag j's pose in tag i's frame, from the layout."""
        return se3_inv(self.T_board_tag[i]) @ self.T_board_tag[j]


def _num(v: Any, key: str, lo: float = 0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < lo:
        raise ConfigError(f"{key} must be a number >= {lo:g}, got {v!r}")
    return float(v)


def normalize_tag_boards(value: Any) -> dict[str, dict[str, Any]]:
    """``estimator.tag_boards`` checked and in its plain form (which parses back to itself):
    ``{name: {sigma_pos_m, sigma_rot_rad, tags: {id: [x, y, z, qx, qy, qz, qw]}}}``."""
    if not isinstance(value, Mapping):
        raise ConfigError(
            "estimator.tag_boards must map board names to {sigma_pos_m, sigma_rot_rad, tags: "
            f"{{id: [x, y, z, qx, qy, qz, qw]}}}}, got {value!r}"
        )
    out: dict[str, dict[str, Any]] = {}
    owner: dict[int, str] = {}
    for name, b in value.items():
        key = f"estimator.tag_boards.{name}"
        if not isinstance(b, Mapping) or not isinstance(b.get("tags"), Mapping) or len(b["tags"]) < 2:
            raise ConfigError(f"{key} needs tags: {{id: [x, y, z, qx, qy, qz, qw]}} with at least two tags")
        extra = sorted(str(k) for k in b if k not in ("sigma_pos_m", "sigma_rot_rad", "tags"))
        if extra:
            raise ConfigError(
                f"{key}: unknown key(s) {', '.join(extra)}; known: sigma_pos_m, sigma_rot_rad, tags"
            )
        tags: dict[int, list[float]] = {}
        for tid, pose in b["tags"].items():
            if isinstance(tid, str) and tid.isdigit():  # a JSON echo (summary.json) names ids as text
                tid = int(tid)
            if isinstance(tid, bool) or not isinstance(tid, int) or tid < 0:
                raise ConfigError(f"{key}.tags: key {tid!r} must be a tag id (an integer >= 0)")
            if tid in owner:
                raise ConfigError(
                    f"{key}.tags: tag {tid} is also on board {owner[tid]!r}; a tag is on one board"
                )
            vals = list(pose) if isinstance(pose, list | tuple) else []
            if len(vals) != 7:
                raise ConfigError(
                    f"{key}.tags.{tid} must be [x, y, z, qx, qy, qz, qw] (T_board_tag), got {pose!r}"
                )
            nums = [_num(v, f"{key}.tags.{tid}", -math.inf) for v in vals]
            n = math.sqrt(sum(q * q for q in nums[3:]))
            if abs(n - 1.0) > 1e-3:
                raise ConfigError(
                    f"{key}.tags.{tid}: the quaternion has norm {n:.6g}; it must be a unit quaternion"
                )
            tags[int(tid)] = nums[:3] + [q / n for q in nums[3:]]
            owner[int(tid)] = str(name)
        out[str(name)] = {
            "sigma_pos_m": _num(b.get("sigma_pos_m", 0.001), f"{key}.sigma_pos_m"),
            "sigma_rot_rad": _num(b.get("sigma_rot_rad", 0.001), f"{key}.sigma_rot_rad"),
            "tags": tags,
        }
    return out


def board_of_tags(boards: Mapping[str, Mapping[str, Any]]) -> dict[int, TagBoard]:
    """Tag id -> its board, from the plain form of :func:`normalize_tag_boards`."""
    out: dict[int, TagBoard] = {}
    for name, b in boards.items():
        poses = {
            int(i): se3_from_pos_quat_xyzw(np.asarray(v[:3]), np.asarray(v[3:])) for i, v in b["tags"].items()
        }
        board = TagBoard(str(name), poses, float(b["sigma_pos_m"]), float(b["sigma_rot_rad"]))
        for i in poses:
            out[i] = board
    return out


def tie_factor(board: TagBoard, key_i: int, key_j: int, i: int, j: int) -> gtsam.BetweenFactorPose3:
    """The between factor T_ti_tj of the layout on the variables of tags i and j."""
    import gtsam  # here: the configuration (normalize_tag_boards) loads without gtsam

    rot = max(math.sqrt(2.0) * board.sigma_rot_rad, MIN_BOARD_SIGMA)
    pos = max(math.sqrt(2.0) * board.sigma_pos_m, MIN_BOARD_SIGMA)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([rot] * 3 + [pos] * 3))
    return gtsam.BetweenFactorPose3(key_i, key_j, gtsam.Pose3(board.relative(i, j)), noise)
