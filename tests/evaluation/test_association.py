"""Association by time: evo's nearest-time rule (evo as the oracle), interpolation, bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eval_synth import from_matrices, load_evo, make_pair, motion, write_tum

from tagvio.errors import EvaluationError, TrajectoryError
from tagvio.evaluation import associate, matching_time_indices
from tagvio.io.trajectory import Trajectory


@pytest.fixture(scope="module")
def evo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return load_evo(tmp_path_factory)


@pytest.mark.parametrize(
    ("keep_frac", "offset_ms", "jitter_ms"),
    [(0.7, 0.0, 4.0), (1.0, -15.0, 4.0), (1.0, 0.0, 9.0), (0.6, 25.0, 3.0)],
)
def test_matches_evo_nearest_time(
    evo: Any, tmp_path: Path, keep_frac: float, offset_ms: float, jitter_ms: float
) -> None:
    est, ref = make_pair(n=300, seed=3, keep_frac=keep_frac, jitter_ms=jitter_ms)
    # the estimate is longer than the reference in the second case: drop every other reference pose
    if keep_frac == 1.0:
        ref = Trajectory(ref.t_ns[::2], ref.p[::2], ref.q_xyzw[::2])
    est = Trajectory(est.t_ns - round(offset_ms * 1e6), est.p, est.q_xyzw)
    fe, fr = write_tum(tmp_path / "est.tum", est), write_tum(tmp_path / "ref.tum", ref)
    r = evo.file_interface.read_tum_trajectory_file(str(fr))
    e = evo.file_interface.read_tum_trajectory_file(str(fe))
    r_s, e_s = evo.sync.associate_trajectories(r, e, max_diff=0.01, offset_2=offset_ms * 1e-3)
    a = associate(est, ref, max_diff_ns=10_000_000, offset_ns=round(offset_ms * 1e6))
    assert len(a) == r_s.num_poses > 10
    np.testing.assert_allclose(a.T_est[:, :3, 3], e_s.positions_xyz, atol=1e-12)
    np.testing.assert_allclose(a.T_ref[:, :3, 3], r_s.positions_xyz, atol=1e-12)
    np.testing.assert_allclose(a.t_est_ns * 1e-9, e_s.timestamps, atol=1e-6)


def test_nearest_rule_ties_and_tolerance() -> None:
    long = np.array([0, 10, 20, 30], dtype=np.int64)
    short = np.array([5, 14, 16, 31, 45, -3, 36, -6], dtype=np.int64)
    i_s, i_l = matching_time_indices(short, long, max_diff_ns=5)
    # 5: tie between 0 and 10 -> the earlier (evo); 14 -> 10; 16 -> 20; 31 -> 30; 45, -6: out of
    # range; -3 -> 0; 36 -> 30 is 6 away > 5: dropped
    assert i_s.tolist() == [0, 1, 2, 3, 5]
    assert i_l.tolist() == [0, 1, 2, 3, 0]
    i_s, i_l = matching_time_indices(np.array([30, 30], dtype=np.int64), long, 0)
    assert i_l.tolist() == [3, 3]  # the same long pose may be taken twice, as in evo


def test_interpolated_reference_is_exact_for_linear_motion() -> None:
    t = np.arange(0, 11, dtype=np.int64) * 100_000_000
    T = np.tile(np.eye(4), (11, 1, 1))
    T[:, 0, 3] = np.arange(11) * 0.5  # 5 m/s along x
    ref = from_matrices(t, T)
    t_e = np.array([50_000_000, 125_000_000, 990_000_000, 1_100_000_000], dtype=np.int64)  # last one outside
    est = from_matrices(t_e, np.tile(np.eye(4), (4, 1, 1)))
    a = associate(est, ref, interpolate=True)
    assert len(a) == 3 and a.interpolated
    np.testing.assert_allclose(a.T_ref[:, 0, 3], t_e[:3] * 1e-9 * 5.0, atol=1e-12)
    assert a.ref_index.tolist() == [-1, -1, -1]


def test_interpolation_close_to_true_motion() -> None:
    est, ref = make_pair(n=400, rate_hz=100.0, seed=1, sigma_p=0.0, sigma_r=0.0)
    a = associate(est, ref, interpolate=True)
    truth = motion((a.t_est_ns - ref.t_ns[0]) * 1e-9)
    assert np.max(np.abs(a.T_ref[:, :3, 3] - truth[:, :3, 3])) < 2e-4


def _traj(t_ns: list[int]) -> Trajectory:
    n = len(t_ns)
    return Trajectory(np.array(t_ns, dtype=np.int64), np.zeros((n, 3)), np.tile([0.0, 0, 0, 1], (n, 1)))


def test_no_overlap_is_a_clear_error() -> None:
    est, ref = make_pair(n=100)
    late = Trajectory(est.t_ns + 3_600_000_000_000, est.p, est.q_xyzw)
    with pytest.raises(
        EvaluationError, match=r"only 0 pose\(s\) of the estimate could be matched.*same clock"
    ):
        associate(late, ref)


def test_single_pose_and_single_match_are_errors() -> None:
    with pytest.raises(EvaluationError, match=r"estimate: has 1 pose\(s\); at least two"):
        associate(_traj([0]), _traj([0, 10]))
    with pytest.raises(EvaluationError, match=r"only 1 pose\(s\)"):
        associate(_traj([0, 10**9]), _traj([0, 10]))


def test_nan_and_non_unit_quaternions_are_rejected() -> None:
    est, ref = make_pair(n=50)
    p = est.p.copy()
    p[7, 1] = np.nan
    with pytest.raises(
        TrajectoryError, match=r"estimate: 1 pose\(s\) have a NaN or infinite position, the first is pose 7"
    ):
        associate(Trajectory(est.t_ns, p, est.q_xyzw), ref)
    q = ref.q_xyzw.copy()
    q[3] *= 1.2
    with pytest.raises(
        TrajectoryError, match=r"reference: 1 quaternion\(s\) are not unit.*pose 3.*norm 1\.2"
    ):
        associate(est, Trajectory(ref.t_ns, ref.p, q))


def test_repeated_and_backward_times_are_matched_as_evo_does() -> None:
    # sorted with repeats (binary search): from above the last copy, from below the first one
    i_s, i_l = matching_time_indices(np.array([10, 12, 8, 30]), np.array([0, 10, 10, 10, 20]), 5)
    assert i_s.tolist() == [0, 1, 2] and i_l.tolist() == [3, 3, 1]
    # times that go back (linear search): the first pose in file order among the nearest
    i_s, i_l = matching_time_indices(np.array([10, 15, 21, 40]), np.array([20, 10, 10, 0, 20]), 5)
    assert i_s.tolist() == [0, 1, 2] and i_l.tolist() == [1, 0, 0]
