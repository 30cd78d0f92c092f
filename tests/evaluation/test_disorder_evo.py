"""Repeated and out-of-order timestamps: kept as evo 1.38 keeps them, so the numbers equal evo's.

evo reads every pose of a file in file order; its association takes, for each pose of the shorter
trajectory, the nearest pose of the longer one by binary search where the longer one's times never
decrease (of repeated times: the last from above, the first from below), else by a linear search
(the first pose in file order among the nearest). These tests write such files, run evo's API on
them and compare the matched poses, ATE and RPE with tagvio's (library and CLI).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eval_synth import G_DEFAULT, load_evo, make_pair

from tagvio.cli.main import main
from tagvio.errors import EvaluationError
from tagvio.evaluation import align, associate, ate, rpe
from tagvio.geometry.lie import se3_exp
from tagvio.io.trajectory import Trajectory, format_seconds_ns, read_trajectory, read_trajectory_with_order

STATS = ("rmse", "mean", "median", "std", "min", "max")


@pytest.fixture(scope="module")
def evo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return load_evo(tmp_path_factory)


def write_tum_raw(path: Path, traj: Trajectory) -> Path:
    """A TUM file in the trajectory's row order (tagvio's writer refuses times that do not increase)."""
    with open(path, "w", encoding="utf-8") as f:
        for t, p, q in zip(traj.t_ns, traj.p, traj.q_xyzw):
            f.write(" ".join([format_seconds_ns(int(t)), *(repr(float(v)) for v in (*p, *q))]) + "\n")
    return path


def _repeat(traj: Trajectory, rows: np.ndarray, seed: int) -> Trajectory:
    """Insert after each of ``rows`` a second pose with the same time and a different pose."""
    rng = np.random.default_rng(seed)
    T = traj.matrices()
    idx = np.sort(np.concatenate([np.arange(len(traj)), rows]))
    T2 = T[idx].copy()
    dup = np.flatnonzero(np.concatenate([[False], idx[1:] == idx[:-1]]))
    T2[dup] = T2[dup] @ se3_exp(rng.normal(0.0, 0.05, (dup.size, 6)))
    return Trajectory.from_matrices(traj.t_ns[idx], T2)


def _swap(traj: Trajectory, rows: np.ndarray) -> Trajectory:
    """Swap the rows i and i + 1 for each i in ``rows`` (times then go back once each)."""
    order = np.arange(len(traj))
    for i in rows:
        order[[i, i + 1]] = order[[i + 1, i]]
    return Trajectory(traj.t_ns[order], traj.p[order], traj.q_xyzw[order])


def _case(name: str) -> tuple[Trajectory, Trajectory]:
    est, ref = make_pair(n=600, seed=5, G=G_DEFAULT, keep_frac=0.7, jitter_ms=4.0)
    if name == "est_repeats":  # the shorter trajectory repeats: every pose of it is matched
        return _repeat(est, np.arange(7, len(est), 41), 1), ref
    if name == "ref_repeats":  # the longer one repeats: evo's binary search picks among the copies
        return est, _repeat(ref, np.arange(3, len(ref), 17), 2)
    if name == "ref_backwards":  # the longer one goes back: evo's linear search
        return est, _repeat(_swap(ref, np.arange(10, len(ref) - 1, 53)), np.arange(5, len(ref), 61), 3)
    # the estimate is the longer trajectory and goes back; the reference repeats
    sub = Trajectory(ref.t_ns[::3], ref.p[::3], ref.q_xyzw[::3])
    return _swap(est, np.arange(4, len(est) - 1, 29)), _repeat(sub, np.arange(2, len(sub), 23), 4)


CASES = ("est_repeats", "ref_repeats", "ref_backwards", "est_longer_backwards")


@pytest.mark.parametrize("case", CASES)
def test_ate_and_rpe_equal_evo_on_disordered_files(evo: Any, tmp_path: Path, case: str) -> None:
    est, ref = _case(case)
    fe, fr = write_tum_raw(tmp_path / "est.tum", est), write_tum_raw(tmp_path / "ref.tum", ref)
    r = evo.file_interface.read_tum_trajectory_file(str(fr))
    e = evo.file_interface.read_tum_trajectory_file(str(fe))
    r, e = evo.sync.associate_trajectories(r, e, max_diff=0.01)
    e = copy.deepcopy(e)
    e.align(r, correct_scale=False)
    m = evo.metrics
    ape = m.APE(m.PoseRelation.translation_part)
    ape.process_data((r, e))
    ape_rot = m.APE(m.PoseRelation.rotation_angle_deg)
    ape_rot.process_data((r, e))
    rpe_t = m.RPE(m.PoseRelation.translation_part, 1.0, m.Unit.meters, 0.1, False)
    rpe_t.process_data((r, e))

    te, order_e = read_trajectory_with_order(fe, on_disorder="keep")
    tr, order_r = read_trajectory_with_order(fr, on_disorder="keep")
    assert len(te) == len(est) and len(tr) == len(ref)  # nothing dropped
    assert not (order_e.clean and order_r.clean)
    a = associate(te, tr)
    assert len(a) == r.num_poses > 100
    np.testing.assert_array_equal(a.T_ref[:, :3, 3], r.positions_xyz)  # the very same poses picked
    T = align(a.T_est, a.T_ref, "se3").apply(a.T_est)
    res = ate(T, a.T_ref)
    np.testing.assert_allclose(res.trans_err_m, ape.error, atol=1e-9)
    stats = ape.get_all_statistics()
    for k in STATS:
        assert getattr(res.trans, k) == pytest.approx(stats[k], abs=1e-9), k
    assert res.rot.rmse == pytest.approx(ape_rot.get_statistic(m.StatisticsType.rmse), abs=1e-7)
    res_rpe = rpe(T, a.T_ref, 1.0, "m")
    assert res_rpe.pairs[:, 1].tolist() == rpe_t.delta_ids
    assert res_rpe.trans.rmse == pytest.approx(rpe_t.get_statistic(m.StatisticsType.rmse), abs=1e-9)

    # the CLI keeps them by default, warns with the counts, and prints/writes evo's numbers
    out_json = tmp_path / "r.json"
    assert main(["evaluate", str(fe), str(fr), "--json", str(out_json)]) == 0
    d = json.loads(out_json.read_text())
    assert d["matched_poses"] == r.num_poses
    assert d["ate"]["translation_m"]["rmse"] == pytest.approx(stats["rmse"], abs=1e-9)
    assert d["rpe"]["translation_m"]["rmse"] == pytest.approx(
        rpe_t.get_statistic(m.StatisticsType.rmse), abs=1e-9)
    assert d["time_order"]["estimate"]["repeated"] == order_e.n_repeated
    assert d["time_order"]["reference"]["backwards"] == order_r.n_backwards


def test_cli_warns_with_the_count_and_the_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, ref = _case("est_repeats")
    fe, fr = write_tum_raw(tmp_path / "est.tum", est), write_tum_raw(tmp_path / "ref.tum", ref)
    n_rep = len(est) - np.unique(est.t_ns).size
    assert n_rep == 11
    assert main(["evaluate", str(fe), str(fr)]) == 0
    err = capsys.readouterr().err
    assert err == (f"warning: {fe}: 11 pose(s) repeat an earlier timestamp; kept in file order, as evo keeps "
                   "them (--on-disorder sort or drop to remove them, error to refuse the file)\n")
    assert main(["evaluate", str(fe), str(fr), "--on-disorder", "error"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"tagvio evaluate: error: {fe}: line 9: timestamp ")
    assert "11 repeated and 0 backward timestamps in all; choose with --on-disorder: keep" in err
    js = tmp_path / "s.json"
    assert main(["evaluate", str(fe), str(fr), "--on-disorder", "sort", "--json", str(js)]) == 0
    assert capsys.readouterr().err == (f"note: {fe}: 11 pose(s) repeat an earlier timestamp; sorted by time, "
                                       "11 repeated pose(s) dropped (the first kept)\n")
    d = json.loads((tmp_path / "s.json").read_text())
    assert d["estimate_poses"] == len(est) - 11
    assert d["time_order"]["estimate"] == {"poses_read": len(est), "poses_kept": len(est) - 11,
                                           "repeated": 11, "backwards": 0, "action": "sorted"}


def test_interpolation_needs_increasing_reference_times(tmp_path: Path) -> None:
    est, ref = _case("ref_repeats")
    with pytest.raises(EvaluationError) as err:
        associate(est, ref, interpolate=True)
    n_rep = len(ref) - np.unique(ref.t_ns).size
    assert str(err.value) == (
        f"reference: {n_rep} repeated and 0 backward timestamps: --interpolate needs reference times that "
        "increase strictly; drop --interpolate or repair the reference with --on-disorder sort or drop")
    fr = write_tum_raw(tmp_path / "ref.tum", ref)
    clean = read_trajectory(fr, on_disorder="sort")
    assert len(associate(est, clean, interpolate=True)) > 100
