"""``tagvio report``: report.html for one run (ground truth from summary.json) and several runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.geometry.lie import se3_exp, se3_from_rt, so3_exp
from tagvio.io.trajectory import Trajectory, write_trajectory


def _run(root: Path, name: str, noise: float, gt_key: bool = True) -> Path:
    rng = np.random.default_rng(1)
    n = 300
    t = np.round((1.7e9 + np.arange(n) * 0.05) * 1e9).astype(np.int64)
    s = np.arange(n) * 0.05
    T = se3_from_rt(
        so3_exp(np.stack([0 * s, 0 * s, 0.3 * s], 1)),
        np.stack([4 * np.cos(0.3 * s), 3 * np.sin(0.3 * s), 0.1 * s], 1),
    )
    write_trajectory(root / "gt.tum", Trajectory.from_matrices(t, T), "tum")
    xi = np.concatenate([rng.normal(0, 0.002, (n, 3)), rng.normal(0, noise, (n, 3))], 1)
    d = root / name
    d.mkdir()
    write_trajectory(d / "trajectory.tum", Trajectory.from_matrices(t, T @ se3_exp(xi)), "tum")
    (d / "summary.json").write_text(
        json.dumps({"frames": n, **({"ground_truth": "../gt.tum"} if gt_key else {})})
    )
    return d


def test_report_one_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _run(tmp_path, "run1", 0.02)
    assert main(["report", str(d), "--dpi", "40"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("run1: ATE RMSE 0.0") and "report written to" in out
    html = (d / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5 and "run1 (smoothed)" in html
    assert "trajectory_online.tum: not present" in html


def test_report_compares_runs_with_a_given_reference(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _run(tmp_path, "a", 0.01, gt_key=False)
    b = _run(tmp_path, "b", 0.05, gt_key=False)
    out = tmp_path / "cmp.html"
    assert (
        main(
            [
                "report",
                str(a),
                str(b),
                "--out",
                str(out),
                "--reference",
                str(tmp_path / "gt.tum"),
                "--dpi",
                "40",
            ]
        )
        == 0
    )
    lines = capsys.readouterr().out.splitlines()
    rmse = [float(ln.split("ATE RMSE ")[1].split(" m")[0]) for ln in lines[:2]]
    assert rmse[0] < rmse[1]
    html = out.read_text()
    assert "a (smoothed)" in html and "b (smoothed)" in html
    # without --reference and none in summary.json: the report says so instead of failing
    assert main(["report", str(a), "--out", str(tmp_path / "x.html"), "--dpi", "40"]) == 0
    assert "no ground truth" in (tmp_path / "x.html").read_text()


def test_report_missing_reference_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _run(tmp_path, "r", 0.01)
    (tmp_path / "gt.tum").unlink()
    assert main(["report", str(d), "--dpi", "40"]) == 1
    err = capsys.readouterr().err
    assert "gt.tum does not exist; pass --reference" in err


def test_report_reference_with_repeated_stamps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A ground truth whose stamps repeat: kept as evo keeps them (with the count), or as --on-disorder
    says; the advice names options tagvio report has."""
    d = _run(tmp_path, "run1", 0.02)
    lines = (tmp_path / "gt.tum").read_text().splitlines(keepends=True)
    gt = tmp_path / "gt_rep.tum"
    gt.write_text("".join(lines[:11] + [lines[10]] * 3 + lines[11:]))  # line 11 (10th pose) three more times
    assert (
        main(["report", str(d), "--reference", str(gt), "--dpi", "30", "--out", str(tmp_path / "r.html")])
        == 0
    )
    captured = capsys.readouterr()
    assert captured.err == (
        f"warning: {gt}: 3 pose(s) repeat an earlier timestamp; kept in file order, as evo "
        "keeps them (--on-disorder sort or drop to remove them, error to refuse the file)\n"
    )
    assert captured.out.startswith("run1: ATE RMSE 0.0")
    assert main(["report", str(d), "--reference", str(gt), "--on-disorder", "error"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"tagvio report: error: {gt}: line 12: timestamp ") and "--on-disorder: keep" in err
    odd = tmp_path / "odd.txt"
    odd.write_text("1 2 3\n")
    assert main(["report", str(d), "--reference", str(odd)]) == 1
    assert capsys.readouterr().err.endswith("; name it with --reference-format tum|euroc|kitti\n")


def test_an_output_folder_is_refused_before_any_work(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    existing = tmp_path / "reports"
    existing.mkdir()
    # the run folder does not even exist: the --out check comes first
    assert main(["report", str(tmp_path / "no-such-run"), "--out", str(existing)]) == 1
    assert capsys.readouterr().err == (f"tagvio report: error: --out {existing}: is a folder; name the "
                                       f"report file, e.g. --out {existing / 'report.html'}\n")
    (tmp_path / "file").write_text("x")
    assert main(["report", str(tmp_path / "no-such-run"), "--out", str(tmp_path / "file" / "r.html")]) == 1
    assert capsys.readouterr().err == (f"tagvio report: error: --out {tmp_path / 'file' / 'r.html'}: "
                                       f"{tmp_path / 'file'} is a file, not a folder; choose another --out\n")


def test_a_run_without_states_gives_a_note_not_a_raw_warning(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    d = _run(tmp_path, "run1", 0.02)
    (d / "states.csv").write_text("#timestamp [ns],p_RS_R_x [m]\n")  # a run that wrote no state
    assert main(["report", str(d), "--dpi", "40"]) == 0
    err = capsys.readouterr().err
    states = d / "states.csv"
    assert err == f'tagvio report: note: UserWarning: loadtxt: input contained no data: "{states}"\n'


def test_the_report_says_why_a_run_did_not_complete(tmp_path: Path) -> None:
    d = _run(tmp_path, "run1", 0.02)
    s = json.loads((d / "summary.json").read_text())
    s.update(status="not_converged", reason="full batch not converged: batch_max_iterations reached",
             batch={"iterations": 1, "converged": False, "stop_reason": "max_iterations"})
    (d / "summary.json").write_text(json.dumps(s))
    assert main(["report", str(d), "--dpi", "40"]) == 0
    html = (d / "report.html").read_text()
    assert "<td>status</td><td>not_converged</td>" in html.replace("\n", "")
    assert "full batch not converged: batch_max_iterations reached" in html
    assert "1 iterations, not converged (max_iterations)" in html
