"""ATE and RPE agree with evo 1.38 (the oracle) on the same TUM files, to 1e-6 m and better."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eval_synth import G_DEFAULT, load_evo, make_pair, write_tum

from tagvio.evaluation import align, associate, ate, rpe
from tagvio.io.trajectory import read_trajectory


@pytest.fixture(scope="module")
def evo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return load_evo(tmp_path_factory)


STATS = ("rmse", "mean", "median", "std", "min", "max")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("evo_oracle")
    est, ref = make_pair(n=900, seed=11, G=G_DEFAULT, scale=1.15, keep_frac=0.75, jitter_ms=4.0)
    return write_tum(d / "est.tum", est), write_tum(d / "ref.tum", ref)


def _evo_pair(evo: Any, files: tuple[Path, Path], method: str) -> tuple[Any, Any]:
    r = evo.file_interface.read_tum_trajectory_file(str(files[1]))
    e = evo.file_interface.read_tum_trajectory_file(str(files[0]))
    r, e = evo.sync.associate_trajectories(r, e, max_diff=0.01)
    if method != "none":
        e = copy.deepcopy(e)
        e.align(r, correct_scale=method == "sim3")
    return r, e


def _ours(files: tuple[Path, Path], method: str) -> tuple[np.ndarray, np.ndarray]:
    a = associate(read_trajectory(files[0]), read_trajectory(files[1]))
    return align(a.T_est, a.T_ref, method).apply(a.T_est), a.T_ref


def _check(stats_evo: dict[str, float], ours: Any, tol: float = 1e-9) -> None:
    for k in STATS:
        assert getattr(ours, k) == pytest.approx(stats_evo[k], abs=tol), k


@pytest.mark.parametrize("method", ["se3", "sim3", "none"])
def test_ate_matches_evo(evo: Any, files: tuple[Path, Path], method: str) -> None:
    r, e = _evo_pair(evo, files, method)
    est, ref = _ours(files, method)
    res = ate(est, ref)
    m = evo.metrics
    ape_t = m.APE(m.PoseRelation.translation_part)
    ape_t.process_data((r, e))
    ape_r = m.APE(m.PoseRelation.rotation_angle_deg)
    ape_r.process_data((r, e))
    assert res.trans.n == len(ape_t.error)
    np.testing.assert_allclose(res.trans_err_m, ape_t.error, atol=1e-9)
    _check(ape_t.get_all_statistics(), res.trans)
    _check(ape_r.get_all_statistics(), res.rot, tol=1e-7)
    if method == "sim3":
        assert res.trans.rmse < 0.1  # the 1.15 scale is corrected
    else:
        assert res.trans.rmse > 0.2


@pytest.mark.parametrize("method", ["se3", "sim3"])
@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs"),
    [
        (1, "f", False),
        (10, "f", False),
        (7, "f", True),
        (1.0, "m", False),
        (2.5, "m", False),
        (1.0, "m", True),
    ],
)
def test_rpe_matches_evo(
    evo: Any, files: tuple[Path, Path], method: str, delta: float, unit: str, all_pairs: bool
) -> None:
    r, e = _evo_pair(evo, files, method)
    est, ref = _ours(files, method)
    res = rpe(est, ref, delta, unit, all_pairs)
    m = evo.metrics
    u = m.Unit.frames if unit == "f" else m.Unit.meters
    ev_t = m.RPE(m.PoseRelation.translation_part, delta, u, 0.1, all_pairs)
    ev_t.process_data((r, e))
    ev_r = m.RPE(m.PoseRelation.rotation_angle_deg, delta, u, 0.1, all_pairs)
    ev_r.process_data((r, e))
    assert res.pairs[:, 1].tolist() == ev_t.delta_ids
    np.testing.assert_allclose(res.trans_err_m, ev_t.error, atol=1e-9)
    _check(ev_t.get_all_statistics(), res.trans)
    _check(ev_r.get_all_statistics(), res.rot, tol=1e-7)


def test_rpe_pairs_from_reference_matches_evo(evo: Any, files: tuple[Path, Path]) -> None:
    r, e = _evo_pair(evo, files, "sim3")
    est, ref = _ours(files, "sim3")
    m = evo.metrics
    ev = m.RPE(m.PoseRelation.translation_part, 1.5, m.Unit.meters, 0.05, True, pairs_from_reference=True)
    ev.process_data((r, e))
    res = rpe(est, ref, 1.5, "m", all_pairs=True, rel_tol=0.05, pairs_from_reference=True)
    assert res.pairs[:, 1].tolist() == ev.delta_ids
    assert res.trans.rmse == pytest.approx(ev.get_statistic(m.StatisticsType.rmse), abs=1e-9)
    # pairs picked on the (scale-corrected) estimate differ from those on the reference
    assert rpe(est, ref, 1.5, "m", all_pairs=True, rel_tol=0.05).pairs.tolist() != res.pairs.tolist()
