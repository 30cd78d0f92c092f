"""Map points against a true map (tagvio.mapping.truth): association by rays, refinement errors."""

from __future__ import annotations

import numpy as np

from tagvio.geometry.camera import PinholeCamera
from tagvio.mapping.map import Map
from tagvio.mapping.truth import associate_points, refinement_errors, truth_by_ray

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
