"""map.ply: exact round trip, header, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import DatasetError
from tagvio.mapping.map import Map
from tagvio.mapping.ply import read_ply, write_map_ply, write_ply


def test_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(50, 3)) * np.array([1e-3, 10.0, 1e4])
    ids = rng.permutation(1000)[:50]
    n_obs = rng.integers(1, 100, 50)
    path = tmp_path / "map.ply"
    write_ply(path, xyz, ids, n_obs)
    back = read_ply(path)
    np.testing.assert_array_equal(back.xyz, xyz)
    np.testing.assert_array_equal(back.ids, ids)
    np.testing.assert_array_equal(back.n_obs, n_obs)
    head = path.read_text().splitlines()[:10]
    assert head[0] == "ply" and head[1] == "format ascii 1.0" and "element vertex 50" in head
    assert head[-1] == "end_header" and "property double x" in head and "property int n_obs" in head


def test_write_map_ply_writes_points_with_positions_only(tmp_path: Path) -> None:
    m = Map()
    ids = m.add_candidates(0, "cam0", np.zeros((3, 2)))
    m.add_observations(ids, 1, "cam0", np.zeros((3, 2)))
    m.set_positions(ids[[0, 2]], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], 1)
    assert write_map_ply(tmp_path / "map.ply", m.snapshot()) == 2
    back = read_ply(tmp_path / "map.ply")
    assert back.ids.tolist() == [0, 2] and back.n_obs.tolist() == [2, 2]
    np.testing.assert_array_equal(back.xyz, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])


def test_empty_map(tmp_path: Path) -> None:
    assert write_map_ply(tmp_path / "e.ply", Map().snapshot()) == 0
    assert read_ply(tmp_path / "e.ply").xyz.shape == (0, 3)


def test_bad_files(tmp_path: Path) -> None:
    p = tmp_path / "x.ply"
    p.write_text("not a ply\n")
    with pytest.raises(DatasetError, match=r"x\.ply:1: missing 'ply' magic line"):
        read_ply(p)
    write_ply(p, np.zeros((3, 3)), [0, 1, 2], [1, 1, 1])
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(DatasetError, match="header says 3 vertices, file has 2"):
        read_ply(p)
    with pytest.raises(DatasetError, match="cannot read"):
        read_ply(tmp_path / "missing.ply")
    with pytest.raises(DatasetError, match="non-finite point coordinates"):
        write_ply(p, [[np.nan, 0.0, 0.0]], [0], [1])
