"""Map points against a true map (tagvio.mapping.truth): association by rays, refinement errors."""

from __future__ import annotations

import numpy as np

from tagvio.geometry.camera import PinholeCamera
from tagvio.mapping.map import Map
from tagvio.mapping.truth import associate_points, refinement_errors, track_drift, truth_by_ray

CAM = PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0)


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _setup() -> tuple[Map, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    L = np.c_[rng.uniform(-1, 1, (40, 2)), rng.uniform(3, 5, 40)]  # true points in front, z = depth
    m = Map()
    times = [10, 20, 30]
    uv0, _ = CAM.project(L - _pose(0.0)[:3, 3])
    ids = m.add_candidates(times[0], "cam0", uv0)
    for k, t in enumerate(times[1:], start=1):
        uv, _ = CAM.project(L - _pose(0.1 * k)[:3, 3])
        m.add_observations(ids, t, "cam0", uv)
    return m, ids, L, rng.normal(0, 0.02, L.shape)


def test_rays_associate_every_point_with_its_landmark() -> None:
    m, ids, L, noise = _setup()
    m.set_positions(ids, L + noise, 30)
    pts = m.points()
    assoc = associate_points(pts, L, CAM, lambda t: _pose(0.1 * (t // 10 - 1)))
    assert len(assoc) == len(ids)
    for pid, k in zip(ids.tolist(), range(len(L))):
        np.testing.assert_array_equal(assoc[pid], L[k])
    # a point whose rays point at nothing is not associated
    far = associate_points(pts, L + np.array([0.0, 0.5, 0.0]), CAM, lambda t: _pose(0.1 * (t // 10 - 1)))
    assert len(far) < len(ids) // 4


def test_truth_by_ray_on_a_plane_and_refinement_bins() -> None:
    m, ids, L, noise = _setup()
    m.set_positions(ids, L + noise, 30)
    m.set_positions(ids, L + 0.5 * noise, 40)

    def intersect_plane_z4(o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = (4.0 - o[:, 2]) / d[:, 2]
        return np.where(s > 0, s, np.inf), np.zeros(len(o), dtype=np.int64)

    truth = truth_by_ray(m.points(), CAM, lambda t: _pose(0.1 * (t // 10 - 1)), intersect_plane_z4)
    assert len(truth) == len(ids)
    for pid, k in zip(ids.tolist(), range(len(L))):  # the first ray hits z = 4 along the true point
        q = truth[pid]
        assert abs(q[2] - 4.0) < 1e-9
        np.testing.assert_allclose(q[:2] / q[2], L[k, :2] / L[k, 2], atol=1e-9)
    exact = {pid: L[k] for pid, k in zip(ids.tolist(), range(len(L)))}
    ref = refinement_errors(m.points(), exact)
    assert ref.n_points == len(ids)
    assert ref.n_obs.tolist() == [3] * len(ids) * 2
    np.testing.assert_allclose(ref.final_err_m, 0.5 * np.linalg.norm(noise, axis=1), atol=1e-12)
    rows = ref.median_by_obs((2, 5))
    assert rows[0][:2] == ("2-4", 2 * len(ids)) and rows[1][1] == 0 and np.isnan(rows[1][2])


def test_track_drift_measures_each_observation_against_the_first_ray() -> None:
    """Points on the plane z = 4 seen from a camera moving along x; later observations slide by a
    known offset growing with age. The map keeps only 3 observations per point, but the first one
    (the truth) survives as ``first_observation``."""
    rng = np.random.default_rng(5)
    P = np.c_[rng.uniform(-1, 1, (20, 2)), np.full(20, 4.0)]
    m = Map(max_observations=3)
    slide = np.array([0.05, -0.02])  # px per frame
    uv0, _ = CAM.project(P)
    ids = m.add_candidates(10, "cam0", uv0)
    for k in range(1, 6):
        uv, _ = CAM.project(P - _pose(0.1 * k)[:3, 3])
        m.add_observations(ids, 10 * (k + 1), "cam0", uv + k * slide)
    pts = m.points()
    assert all(len(p.observations) == 3 and p.first_observation is not None for p in pts)
    assert all(p.first_observation.t_ns == 10 for p in pts)

    def intersect_plane_z4(o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = (4.0 - o[:, 2]) / d[:, 2]
        return np.where(s > 0, s, np.inf), np.zeros(len(o), dtype=np.int64)

    d = track_drift(pts, CAM, lambda t: _pose(0.1 * (t // 10 - 1)), intersect_plane_z4)
    assert sorted(set(d.age.tolist())) == [3, 4, 5]  # the stored ones: ages n_obs - 3 .. n_obs - 1
    np.testing.assert_allclose(d.err_px, d.age * np.linalg.norm(slide), atol=1e-9)
    np.testing.assert_allclose(d.depth_m, 4.0, atol=1e-12)
    rows = d.by_age((1, 4, 10))
    assert rows[0][:2] == ("1-3", 20) and rows[1][:2] == ("4-9", 40) and rows[2][1] == 0
    np.testing.assert_allclose(rows[0][2], 3 * np.linalg.norm(slide), atol=1e-9)
