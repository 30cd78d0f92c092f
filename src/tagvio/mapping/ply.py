"""``map.ply``: map points as an ASCII PLY point cloud (x y z in the world frame, metres; id; n_obs).

Written with 17 significant digits, so reading gives back exactly the written float64 values.
Viewers (MeshLab, CloudCompare, Open3D) read the file as a vertex-only cloud.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import DatasetError
from tagvio.mapping.map import MapSnapshot

__all__ = ["PlyPoints", "read_ply", "write_map_ply", "write_ply"]

_PROPS = ("x", "y", "z", "id", "n_obs")


@dataclass(frozen=True)
class PlyPoints:
    """Points read from a ``map.ply``: ``xyz`` (N, 3) metres, ``ids`` (N,), ``n_obs`` (N,)."""

    xyz: NDArray[np.float64]
    ids: NDArray[np.int64]
    n_obs: NDArray[np.int64]


def write_ply(
    path: str | os.PathLike[str],
    xyz: ArrayLike,
    ids: ArrayLike,
    n_obs: ArrayLike,
    comment: str = "tagvio map points, world frame, metres",
) -> None:
    """Write points (N, 3) with their ids and observation counts as ASCII PLY."""
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    i = np.asarray(ids, dtype=np.int64).ravel()
    n = np.asarray(n_obs, dtype=np.int64).ravel()
    if not (p.shape[0] == i.shape[0] == n.shape[0]):
        raise DatasetError(
            f"write_ply {path}: {p.shape[0]} points, {i.shape[0]} ids, {n.shape[0]} n_obs differ"
        )
    if not np.all(np.isfinite(p)):
        raise DatasetError(
            f"write_ply {path}: non-finite point coordinates (write only points with a position)"
        )
    header = [
        "ply",
        "format ascii 1.0",
        f"comment {comment}",
        f"element vertex {p.shape[0]}",
        "property double x",
        "property double y",
        "property double z",
        "property int id",
        "property int n_obs",
        "end_header",
    ]
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "w", encoding="ascii", newline="\n") as f:
        f.write("\n".join(header) + "\n")
        if p.shape[0]:
            table = np.empty((p.shape[0], 5), dtype=object)
            table[:, :3] = p
            table[:, 3] = i
            table[:, 4] = n
            np.savetxt(f, table, fmt=["%.17g", "%.17g", "%.17g", "%d", "%d"], delimiter=" ")
    os.replace(tmp, out)


def write_map_ply(path: str | os.PathLike[str], snapshot: MapSnapshot) -> int:
    """Write the points with a position of a :class:`~tagvio.mapping.map.MapSnapshot`; returns how many."""
    m = snapshot.with_position()
    write_ply(path, snapshot.p_w_l[m], snapshot.ids[m], snapshot.n_obs[m])
    return int(m.sum())


def read_ply(path: str | os.PathLike[str]) -> PlyPoints:
    """Read an ASCII PLY written by :func:`write_ply` (vertex element with x y z id n_obs)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="ascii").splitlines()
    except OSError as exc:
        raise DatasetError(f"read_ply: cannot read {p}: {exc}") from exc
    except UnicodeDecodeError:
        raise DatasetError(f"read_ply {p}: not an ASCII PLY (binary PLY is not supported)") from None
    if not lines or lines[0].strip() != "ply":
        raise DatasetError(f"read_ply {p}:1: missing 'ply' magic line")
    n_vertex = None
    props: list[str] = []
    end = None
    for k, line in enumerate(lines[1:], start=1):
        w = line.split()
        if not w or w[0] == "comment":
            continue
        if w[0] == "format" and w[1:2] != ["ascii"]:
            raise DatasetError(f"read_ply {p}:{k + 1}: format {w[1:]} not supported; use ascii 1.0")
        if w[0] == "element" and len(w) == 3 and w[1] == "vertex":
            n_vertex = int(w[2])
        elif w[0] == "property":
            props.append(w[-1])
        elif w[0] == "end_header":
            end = k
            break
    if end is None or n_vertex is None:
        raise DatasetError(f"read_ply {p}: header without 'element vertex N' or 'end_header'")
    if tuple(props) != _PROPS:
        raise DatasetError(f"read_ply {p}: vertex properties {props}, expected {list(_PROPS)}")
    body = lines[end + 1 : end + 1 + n_vertex]
    if len(body) != n_vertex:
        raise DatasetError(
            f"read_ply {p}: header says {n_vertex} vertices, file has {len(body)} (truncated?)"
        )
    if n_vertex == 0:
        return PlyPoints(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    try:
        xyz = np.array([[float(v) for v in r.split()[:3]] for r in body])
        ints = np.array([[int(v) for v in r.split()[3:5]] for r in body], dtype=np.int64)
    except ValueError as exc:
        raise DatasetError(f"read_ply {p}: malformed vertex row ({exc})") from None
    if xyz.shape != (n_vertex, 3) or ints.shape != (n_vertex, 2):
        raise DatasetError(f"read_ply {p}: each vertex row needs 5 values")
    return PlyPoints(xyz, ints[:, 0], ints[:, 1])
