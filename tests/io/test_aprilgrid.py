"""Kalibr's AprilGrid target file: Kalibr's ids, corner order and frame, the simulator's grids and
the real grid's tag map agree with it; round trip; errors name the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import TagMapError
from tagvio.io.aprilgrid import AprilGrid, read_aprilgrid, write_aprilgrid
from tagvio.io.tagmap import read_tag_map, read_target

KALIBR = "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n"


def _target(tmp_path: Path, text: str = KALIBR) -> Path:
    p = tmp_path / "aprilgrid.yaml"
    p.write_text(text)
    return p


def test_kalibr_grid_points_and_corner_index() -> None:
    # aslam_cv's 2x2 example: points 0-1-2-3 along the bottom row, 12-13-14-15 along the top.
    g = AprilGrid(2, 2, 1.0, 0.5)
    pts = g.grid_points()
    assert np.allclose(pts[:4, :2], [[0, 0], [1, 0], [1.5, 0], [2.5, 0]])
    assert np.allclose(pts[[4, 8, 12], :2], [[0, 1], [0, 1.5], [0, 2.5]])
    assert g.grid_point_index(0) == (0, 1, 5, 4) and g.grid_point_index(3) == (10, 11, 15, 14)
    for i in g.tag_ids:  # our corners (bl, br, tr, tl) are Kalibr's pIdx points
        assert np.allclose(g.tag_corners(i), pts[list(g.grid_point_index(i))])


def test_read_matches_real_grid_map(tmp_path: Path, cam_april_tags: Path) -> None:
    """The real EuRoC grid's tags.yaml (36 tags, 0.088 m, spacing 0.3) is the Kalibr file's map."""
    m, grid = read_target(_target(tmp_path))
    assert grid == AprilGrid(6, 6, 0.088, 0.3)
    ref = read_tag_map(cam_april_tags / "tags.yaml")
    assert len(m) == len(ref) == 36
    for t in ref.tags:
        mine = m.get(t.family, t.tag_id)
        assert mine is not None and mine.size == t.size
        assert np.allclose(mine.T_m_t, t.T_m_t, atol=1e-6)
    # `tagvio run --tag-map aprilgrid.yaml` reads it through read_tag_map
    again = read_tag_map(_target(tmp_path))
    assert [t.key for t in again.tags] == [t.key for t in m.tags]
    assert all(np.array_equal(a.T_m_t, b.T_m_t) for a, b in zip(again.tags, m.tags))


def test_simulator_grid_agrees_with_kalibr() -> None:
    """The simulator's GridSpec (ids from the bottom-left tag, spacing a fraction of the size) puts
    each tag where Kalibr's grid frame does (origin: tag 0's bottom-left corner; axes: the plane's)."""
    from tagvio.sim.spec import GridSpec, RoomSpec, WorldSpec
    from tagvio.sim.world import build_world

    spec = GridSpec("tag36h11", rows=3, cols=4, size=0.1, spacing=0.3, plane="wall_north", corner=(2.0, 1.0))
    world = build_world(WorldSpec(room=RoomSpec(), grids=(spec,)))
    plane = next(p for p in world.planes if p.name == "wall_north")
    T_w_g = np.eye(4)
    T_w_g[:3, 0], T_w_g[:3, 1], T_w_g[:3, 2] = plane.e_u, plane.e_v, plane.normal
    T_w_g[:3, 3] = plane.origin + (2.0 - 0.05) * plane.e_u + (1.0 - 0.05) * plane.e_v
    grid = AprilGrid(4, 3, 0.1, 0.3)
    poses = world.tag_poses_w()
    assert set(poses) == {("tag36h11", i) for i in grid.tag_ids}
    for i in grid.tag_ids:
        T_g_t = np.linalg.inv(T_w_g) @ poses[("tag36h11", i)]
        assert np.allclose(T_g_t[:3, :3], np.eye(3), atol=1e-12)
        assert np.allclose(T_g_t[:3, 3], grid.tag_center(i), atol=1e-12)


def test_round_trip(tmp_path: Path) -> None:
    g = AprilGrid(7, 5, 0.0412, 0.25)
    p = tmp_path / "out.yaml"
    write_aprilgrid(p, g)
    assert read_aprilgrid(p) == g


@pytest.mark.parametrize(("text", "message"), [
    ("target_type: 'checkerboard'\ntargetCols: 6\ntargetRows: 7\n",
     "target_type 'checkerboard' is not supported"),
    ("target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\n", "missing tagSpacing"),
    (KALIBR + "tagSpaceing: 0.3\n", "unknown keys ['tagSpaceing']"),
    (KALIBR.replace("tagSize: 0.088", "tagSize: -0.088"), "field tagSize must be > 0"),
    (KALIBR.replace("tagCols: 6", "tagCols: six"), "field tagCols must be an integer"),
    (KALIBR.replace("tagSpacing: 0.3", "tagSpacing: 26.4"), "fraction of tagSize"),
    (KALIBR.replace("tagCols: 6", "tagCols: 600"), "tag36h11 has ids 0 to 586"),
])
def test_bad_target(tmp_path: Path, text: str, message: str) -> None:
    p = _target(tmp_path, text)
    with pytest.raises(TagMapError, match=str(p)) as err:
        read_tag_map(p)
    assert message in str(err.value)
