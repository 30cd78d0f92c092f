"""``tagvio evaluate``: table, JSON and plots; clear errors for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.evaluation import EvaluationConfig, evaluate_trajectories
from tagvio.geometry.lie import se3_exp, se3_from_rt, so3_exp
from tagvio.io.trajectory import Trajectory, read_trajectory, write_trajectory


def _pair(tmp_path: Path, n: int = 400) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    t = np.round((1.7e9 + np.arange(n) * 0.05) * 1e9).astype(np.int64)
    s = np.arange(n) * 0.05
    T = se3_from_rt(
        so3_exp(np.stack([0 * s, 0 * s, 0.3 * s], 1)),
        np.stack([4 * np.cos(0.3 * s), 3 * np.sin(0.3 * s), 0.1 * s], 1),
    )
    G = se3_from_rt(so3_exp(np.array([0.0, 0.0, 0.8])), np.array([1.0, 2.0, 0.0]))
    xi = np.concatenate([rng.normal(0, 0.005, (n, 3)), rng.normal(0, 0.03, (n, 3))], 1)
    est = Trajectory.from_matrices(t[::2] + 2_000_000, (G @ T @ se3_exp(xi))[::2])
    ref = Trajectory.from_matrices(t, T)
    write_trajectory(tmp_path / "est.tum", est, "tum")
    write_trajectory(tmp_path / "gt.csv", ref, "euroc")
    return tmp_path / "est.tum", tmp_path / "gt.csv"


def test_evaluate_prints_writes_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, ref = _pair(tmp_path)
    code = main(
        [
            "evaluate",
            str(est),
            str(ref),
            "--align",
            "se3",
            "--segments",
            "2,5",
            "--delta",
            "10",
            "--delta-unit",
            "f",
            "--json",
            str(tmp_path / "r.json"),
            "--plot",
            str(tmp_path / "plots"),
            "--dpi",
            "40",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "200 of 200 poses matched with 400 reference poses" in out
    assert "ATE translation [m]" in out and "RPE translation [m] (d=10 f)" in out
    res = json.loads((tmp_path / "r.json").read_text())
    lib = evaluate_trajectories(
        read_trajectory(est),
        read_trajectory(ref),
        EvaluationConfig(align="se3", rpe_delta=10, rpe_unit="f", segments_m=(2.0, 5.0)),
    )
    assert res["ate"]["translation_m"]["rmse"] == pytest.approx(lib.ate.trans.rmse, abs=1e-12)
    assert res["rpe"]["translation_m"]["rmse"] == pytest.approx(lib.rpe.trans.rmse, abs=1e-12)  # type: ignore[union-attr]
    assert [s["length_m"] for s in res["segments"]] == [2.0, 5.0]
    assert res["alignment"]["method"] == "se3" and res["matched_poses"] == 200
    assert 0.02 < res["ate"]["translation_m"]["rmse"] < 0.06  # the noise level, once aligned
    files = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert files == [
        "axis_errors.png",
        "errors_over_time.png",
        "segments_boxplot.png",
        "trajectory_3d.png",
        "trajectory_side.png",
        "trajectory_xy.png",
    ]


def test_offset_and_tolerance_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, ref = _pair(tmp_path)
    # the estimate is 2 ms late: a 1 ms tolerance matches nothing, unless the offset is given
    assert main(["evaluate", str(est), str(ref), "--max-diff-ms", "1"]) == 1
    err = capsys.readouterr().err
    assert "tagvio evaluate: error: associate: only 0 pose(s)" in err and "--offset-ms" in err
    assert main(["evaluate", str(est), str(ref), "--max-diff-ms", "1", "--offset-ms", "-2"]) == 0
    assert "200 of 200 poses matched" in capsys.readouterr().out


def test_bad_input_gives_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, ref = _pair(tmp_path)
    # a TUM reference read as EuRoC
    assert main(["evaluate", str(est), str(est), "--ref-format", "euroc"]) == 1
    err = capsys.readouterr().err
    assert f"{est}: line 2 has 1 fields, expected at least 8 (EuRoC" in err
    # a reference whose times are not in seconds (ns written into a TUM file)
    ns = tmp_path / "ns.tum"
    ns.write_text("".join(f"{int(t)} 0 0 0 0 0 0 1\n" for t in read_trajectory(ref).t_ns[:50]))
    assert main(["evaluate", str(est), str(ns)]) == 1
    assert "ns.tum: line 1" in capsys.readouterr().err
    assert main(["evaluate", str(est), str(ref), "--segments", "2,x"]) == 1
    assert "--segments: expected comma-separated lengths" in capsys.readouterr().err
    one = tmp_path / "one.tum"
    one.write_text("1700000000.0 0 0 0 0 0 0 1\n")
    assert main(["evaluate", str(one), str(ref)]) == 1
    assert "estimate: has 1 pose(s)" in capsys.readouterr().err
    bad = tmp_path / "bad.tum"
    bad.write_text("1700000000.0 0 0 0 0 0 0 1\n1700000000.05 0 0 0 0 0 0 2\n")
    assert main(["evaluate", str(bad), str(ref)]) == 1
    assert "bad.tum: line 2: quaternion" in capsys.readouterr().err
    assert main(["evaluate", str(est), str(ref), "--delta", "1000"]) == 0
    assert "rpe: not computed: RPE: delta = 1000 metres produced no pose pairs" in capsys.readouterr().out


def test_rpe_line_names_the_path_the_pairs_are_picked_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a reference moving 0.102 m and an estimate that stands still (a failed run): the RPE line used
    # to say "from a path of 0.000 m" beside "reference path 0.102 m"
    t = (1_700_000_000_000_000_000 + np.arange(52) * 100_000_000).astype(np.int64)
    x = np.arange(52) * 0.002
    q = np.tile([0.0, 0.0, 0.0, 1.0], (52, 1))
    write_trajectory(tmp_path / "ref.tum", Trajectory(t, np.stack([x, 0 * x, 0 * x], 1), q), "tum")
    write_trajectory(tmp_path / "est.tum", Trajectory(t, np.zeros((52, 3)), q), "tum")
    assert main(["evaluate", str(tmp_path / "est.tum"), str(tmp_path / "ref.tum"), "--align", "none"]) == 0
    out = capsys.readouterr().out
    assert "reference path 0.102 m" in out
    assert (
        "rpe: not computed: RPE: delta = 1 metres produced no pose pairs from the aligned estimate's path "
        "of 0.000 m (pairs are picked on the estimate, as evo does; the reference's path is 0.102 m: "
        "--pairs-from-reference picks them there); use a smaller --delta\n"
    ) in out
    args = ["evaluate", str(tmp_path / "est.tum"), str(tmp_path / "ref.tum"), "--pairs-from-reference"]
    assert main([*args, "--align", "none"]) == 0
    assert (
        "rpe: not computed: RPE: delta = 1 metres produced no pose pairs from the reference's path of "
        "0.102 m (pairs picked on the reference); use a smaller --delta\n"
    ) in capsys.readouterr().out
    assert main([*args, "--align", "none", "--delta", "0.05"]) == 0
    assert "RPE translation [m] (d=0.05 m)" in capsys.readouterr().out
