"""Kalibr's AprilGrid target file (``target_type: aprilgrid``), read and written.

File format (Kalibr's ``aprilgrid.yaml``)::

    target_type: 'aprilgrid'
    tagCols: 6        # tags in x
    tagRows: 6        # tags in y
    tagSize: 0.088    # black square edge (m)
    tagSpacing: 0.3   # gap between tags as a fraction of tagSize

The grid as Kalibr defines it (aslam_cv ``GridCalibrationTargetAprilgrid``: ``createGridPoints``
and ``computeObservation``): tag36h11, ids ``0 .. tagRows * tagCols - 1`` row by row from the
bottom-left tag (id ``i`` in column ``i % tagCols``, row ``i // tagCols``); the target frame's
origin is the bottom-left corner of tag 0's black square, x along the rows (to the right), y up
the columns, z = x cross y out of the printed side (towards a camera that sees it); a tag's corners
in the order bottom-left, bottom-right, top-right, top-left (tagvio's order), tag ``i``'s corner
``j`` at Kalibr's grid point ``pIdx[j]``. Tag ``i``'s centre is at
``((col + 0.5) * s + col * g, (row + 0.5) * s + row * g, 0)`` with ``s = tagSize`` and
``g = tagSpacing * tagSize``; its frame has the target's axes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, TagMapError
from tagvio.io.yamlio import field_float, field_int, format_float, load_yaml_mapping, write_text_atomic

__all__ = [
    "APRILGRID_FAMILY",
    "AprilGrid",
    "aprilgrid_of_mapping",
    "is_kalibr_target",
    "load_target_mapping",
    "read_aprilgrid",
    "write_aprilgrid",
]

FloatArray = NDArray[np.float64]

#: Kalibr's AprilGrid is always tag36h11 (``AprilTags::tagCodes36h11``).
APRILGRID_FAMILY = "tag36h11"
_KEYS = ("target_type", "tagCols", "tagRows", "tagSize", "tagSpacing")
_TAG36H11_CODES = 587


@dataclass(frozen=True)
class AprilGrid:
    """An AprilGrid: ``tag_cols`` x ``tag_rows`` tags of edge ``tag_size`` (m), gaps of
    ``tag_spacing * tag_size``, ids from ``first_id`` (0 in Kalibr's files; the simulator's grids
    may start elsewhere)."""

    tag_cols: int
    tag_rows: int
    tag_size: float
    tag_spacing: float
    first_id: int = 0
    family: str = APRILGRID_FAMILY

    @property
    def n_tags(self) -> int:
        return self.tag_cols * self.tag_rows

    @property
    def pitch(self) -> float:
        """Distance between neighbouring tags' centres (m)."""
        return self.tag_size * (1.0 + self.tag_spacing)

    @property
    def tag_ids(self) -> tuple[int, ...]:
        return tuple(range(self.first_id, self.first_id + self.n_tags))

    def tag_center(self, tag_id: int) -> FloatArray:
        """Centre (3,) of tag ``tag_id`` in the target frame."""
        i = tag_id - self.first_id
        if not 0 <= i < self.n_tags:
            raise TagMapError(
                f"tag id {tag_id} is not on this {self.tag_cols}x{self.tag_rows} AprilGrid "
                f"(ids {self.first_id}..{self.first_id + self.n_tags - 1})"
            )
        col, row = i % self.tag_cols, i // self.tag_cols
        return np.array([0.5 * self.tag_size + col * self.pitch, 0.5 * self.tag_size + row * self.pitch, 0.0])

    def tag_corners(self, tag_id: int) -> FloatArray:
        """Corners (4, 3) of tag ``tag_id`` in the target frame: bottom-left, bottom-right,
        top-right, top-left."""
        h = 0.5 * self.tag_size
        return self.tag_center(tag_id) + np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])

    def grid_points(self) -> FloatArray:
        """Kalibr's ``_points`` (4 * n_tags, 3): row ``r * 2 * tagCols + c`` of the
        ``2 tagRows x 2 tagCols`` corner grid (``createGridPoints``)."""
        rows, cols = 2 * self.tag_rows, 2 * self.tag_cols
        r, c = np.divmod(np.arange(rows * cols), cols)
        x = (c // 2) * self.pitch + (c % 2) * self.tag_size
        y = (r // 2) * self.pitch + (r % 2) * self.tag_size
        return np.stack([x, y, np.zeros_like(x)], axis=1).astype(np.float64)

    def grid_point_index(self, tag_id: int) -> tuple[int, int, int, int]:
        """Kalibr's ``pIdx``: the grid points of tag ``tag_id``'s corners (our corner order)."""
        i = tag_id - self.first_id
        cols = 2 * self.tag_cols
        base = (i // self.tag_cols) * cols * 2 + (i % self.tag_cols) * 2
        return (base, base + 1, base + cols + 1, base + cols)


def is_kalibr_target(d: Any) -> bool:
    """Whether a YAML mapping is a Kalibr target file (it has ``target_type``)."""
    return isinstance(d, dict) and "target_type" in d


def aprilgrid_of_mapping(d: dict[str, Any], path: str | os.PathLike[str]) -> AprilGrid:
    """An :class:`AprilGrid` from a Kalibr target file's mapping; errors name the file and key."""
    kind = d.get("target_type")
    if kind != "aprilgrid":
        raise TagMapError(
            f"{path}: target_type {kind!r} is not supported; tagvio reads Kalibr's "
            "'aprilgrid' targets (checkerboards and circle grids have no tag ids) or a "
            "tags.yaml tag map"
        )
    missing = [k for k in _KEYS if d.get(k) is None]
    if missing:
        raise TagMapError(
            f"{path}: missing {', '.join(missing)}; an aprilgrid target needs {', '.join(_KEYS)}"
        )
    unknown = [k for k in d if k not in _KEYS]
    if unknown:
        raise TagMapError(f"{path}: unknown keys {unknown}; an aprilgrid target holds {', '.join(_KEYS)}")
    try:
        cols = field_int(d["tagCols"], path, "tagCols", positive=True)
        rows = field_int(d["tagRows"], path, "tagRows", positive=True)
        size = field_float(d["tagSize"], path, "tagSize", positive=True)
        spacing = field_float(d["tagSpacing"], path, "tagSpacing", positive=True)
    except TagMapError:
        raise
    except CalibrationError as exc:
        raise TagMapError(str(exc)) from exc
    if cols * rows > _TAG36H11_CODES:
        raise TagMapError(
            f"{path}: a {cols}x{rows} grid needs tag36h11 ids up to {cols * rows - 1}; "
            f"tag36h11 has ids 0 to {_TAG36H11_CODES - 1}"
        )
    if spacing > 10.0:
        raise TagMapError(
            f"{path}: tagSpacing {spacing:g} is the gap as a fraction of tagSize "
            "(Kalibr's example: 0.3), not metres"
        )
    return AprilGrid(cols, rows, size, spacing)


def load_target_mapping(path: str | os.PathLike[str]) -> tuple[Path, dict[str, Any]]:
    """A target or tag map file's YAML mapping; a reading error is a
    :class:`~tagvio.errors.TagMapError` naming the file."""
    p = Path(path)
    try:
        return p, load_yaml_mapping(p)
    except TagMapError:
        raise
    except CalibrationError as exc:
        raise TagMapError(str(exc)) from exc


def read_aprilgrid(path: str | os.PathLike[str]) -> AprilGrid:
    """Read a Kalibr ``aprilgrid.yaml``; every error is a :class:`~tagvio.errors.TagMapError`
    naming the file (and the key)."""
    p, d = load_target_mapping(path)
    if not is_kalibr_target(d):
        raise TagMapError(f"{p}: not a Kalibr target file (no target_type key); expected {', '.join(_KEYS)}")
    return aprilgrid_of_mapping(d, p)


def write_aprilgrid(path: str | os.PathLike[str], grid: AprilGrid) -> None:
    """Write Kalibr's ``aprilgrid.yaml`` (a grid whose ids start at 0: Kalibr's have no offset)."""
    if grid.first_id:
        raise TagMapError(
            f"{path}: a Kalibr aprilgrid's ids start at 0; this grid's start at {grid.first_id}"
        )
    lines = [
        "target_type: 'aprilgrid'\n",
        f"tagCols: {grid.tag_cols}\n",
        f"tagRows: {grid.tag_rows}\n",
        f"tagSize: {format_float(grid.tag_size)}\n",
        f"tagSpacing: {format_float(grid.tag_spacing)}\n",
    ]
    write_text_atomic(path, "".join(lines))
