"""On real EuRoC V1_02 ground truth (83.5 s, 40 Hz): agreement with evo, and 4-DoF alignment."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eval_synth import load_evo, write_tum

from tagvio.evaluation import EvaluationConfig, evaluate_trajectories
from tagvio.geometry.lie import se3_exp, se3_from_rt, so3_exp
from tagvio.io.trajectory import Trajectory, read_trajectory


@pytest.fixture(scope="module")
def evo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return load_evo(tmp_path_factory)


GT = Path("mav0") / "gt0" / "data.csv"


def _estimate(ref: Trajectory, yaw_only: bool, seed: int = 7) -> Trajectory:
    """Every 2nd pose, 3 ms late, with a random-walk drift, in a frame rotated by G."""
    rng = np.random.default_rng(seed)
    T = ref.matrices()[::2]
    n = T.shape[0]
    drift = np.cumsum(rng.normal(0, 0.003, (n, 3)), axis=0)
    xi = np.concatenate([rng.normal(0, 0.003, (n, 3)), np.zeros((n, 3))], axis=1)
    T = T @ se3_exp(xi)
    T[:, :3, 3] += drift
    rv = np.array([0.0, 0.0, 1.1]) if yaw_only else np.array([0.1, -0.05, 1.1])
    G = se3_from_rt(so3_exp(rv), np.array([4.0, -2.0, 0.3]))
    return Trajectory.from_matrices(ref.t_ns[::2] + 3_000_000, G @ T)


def test_real_ground_truth_agrees_with_evo(euroc_v102_excerpt: Path, evo: Any, tmp_path: Path) -> None:
    gt_file = euroc_v102_excerpt / GT
    ref = read_trajectory(gt_file)
    assert len(ref) == 3340
    est_file = write_tum(tmp_path / "est.tum", _estimate(ref, yaw_only=False))
    est = read_trajectory(est_file)
    r0 = evo.file_interface.read_euroc_csv_trajectory(str(gt_file))
    e0 = evo.file_interface.read_tum_trajectory_file(str(est_file))
    r, e = evo.sync.associate_trajectories(r0, e0, max_diff=0.01)
    m = evo.metrics
    for method in ("se3", "sim3", "none"):
        ee = copy.deepcopy(e)
        if method != "none":
            ee.align(r, correct_scale=method == "sim3")
        ape = m.APE(m.PoseRelation.translation_part)
        ape.process_data((r, ee))
        rpe_m = m.RPE(m.PoseRelation.translation_part, 1.0, m.Unit.meters)
        rpe_m.process_data((r, ee))
        res = evaluate_trajectories(est, ref, EvaluationConfig(align=method, rpe_delta=1.0, rpe_unit="m"))
        assert len(res.association) == r.num_poses == 1670
        assert res.ate.trans.rmse == pytest.approx(ape.get_statistic(m.StatisticsType.rmse), abs=1e-9)
        assert res.ate.trans.max == pytest.approx(ape.get_statistic(m.StatisticsType.max), abs=1e-9)
        assert res.rpe is not None and res.rpe.trans.n == len(rpe_m.error)
        assert res.rpe.trans.rmse == pytest.approx(rpe_m.get_statistic(m.StatisticsType.rmse), abs=1e-9)
    assert 75.0 < res.path_length_m < 77.0  # V1_02 excerpt: ~76 m


def test_posyaw_alignment_on_real_motion(euroc_v102_excerpt: Path) -> None:
    ref = read_trajectory(euroc_v102_excerpt / GT)
    est = _estimate(ref, yaw_only=True)
    yaw = evaluate_trajectories(est, ref, EvaluationConfig(align="posyaw"))
    se3 = evaluate_trajectories(est, ref, EvaluationConfig(align="se3"))
    # the frame differs by yaw + translation only: 4-DoF and SE(3) alignments agree closely
    assert yaw.alignment.yaw_deg() == pytest.approx(-np.degrees(1.1), abs=0.5)
    assert yaw.ate.trans.rmse == pytest.approx(se3.ate.trans.rmse, rel=0.1)
    # a tilted frame cannot be removed by the 4-DoF alignment: the rotation error shows it
    tilted = evaluate_trajectories(_estimate(ref, yaw_only=False), ref, EvaluationConfig(align="posyaw"))
    assert tilted.ate.rot.median > 5.0 > yaw.ate.rot.median
    # relative errors are alignment-invariant for SE(3)-type alignments
    assert yaw.segments[0].trans.mean == pytest.approx(se3.segments[0].trans.mean, rel=1e-9)
