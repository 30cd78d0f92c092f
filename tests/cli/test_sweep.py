"""``tagvio sweep``: its errors before anything runs, Ray missing, and Ctrl-C on a local Ray."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tagvio.cli.main import main


def test_an_unknown_override_key_is_an_error_before_ray_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # not even needed: the file is checked first
    (tmp_path / "s.yaml").write_text("recordings: [{scenario: default}]\ngrid: {estimator.batchsize: [4]}\n")
    assert main(["sweep", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"tagvio sweep: error: {tmp_path / 's.yaml'}: grid estimator.batchsize=4: ")
    assert "batch_size" in err and not (tmp_path / "out").exists()


def test_without_ray_it_says_how_to_install_it(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    (tmp_path / "s.yaml").write_text("recordings: [{scenario: default}]\n")
    assert main(["sweep", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out")]) == 1
    assert 'pip install "tagvio[cluster]"' in capsys.readouterr().err


def test_ctrl_c_keeps_finished_cells_and_stops_the_ray_it_started(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason='tagvio sweep needs Ray: pip install -e ".[cluster]"')
    psutil = pytest.importorskip("psutil", reason="psutil (installed with Ray) lists the Ray processes")
    (tmp_path / "s.yaml").write_text("recordings: [{scenario: default, duration_s: 2, seeds: [0, 1]},\n"
                                     "             {scenario: default, duration_s: 60, name: long}]\n"
                                     "cell_reports: false\n")
    out = tmp_path / "out"
    # a session of its own: Ctrl-C in a terminal signals the whole foreground process group. SIGINT
    # at its default there, as in a terminal's foreground job: a test run started in the background
    # by a shell without job control inherits it ignored, and tagvio keeps an ignored SIGINT so
    proc = subprocess.Popen([sys.executable, "-m", "tagvio.cli.main", "sweep", str(tmp_path / "s.yaml"),
                             "--out", str(out), "--jobs", "2", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    long_cell = out / "cells" / "long-seed0" / "set0"
    try:
        deadline = time.monotonic() + 240
        short = [out / "cells" / f"default-2s-seed{s}" / "set0" / "cell.json" for s in (0, 1)]
        while not (all(p.is_file() for p in short) and (long_cell / "running.json").is_file()):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1]
            time.sleep(0.2)
        ray_processes = psutil.Process(proc.pid).children(recursive=True)
        assert ray_processes
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted; finished cells are complete" in err
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [(r["recording"], r["status"]) for r in rows] == [
        ("default-2s", "ok"), ("default-2s", "ok"), ("long", "interrupted")]
    assert not (long_cell / "cell.json").exists()
    _, alive = psutil.wait_procs(ray_processes, timeout=30)
    assert not alive, [p.cmdline()[:2] for p in alive]


def test_dry_run_prints_each_cell_as_the_commands_it_is(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # not needed
    (tmp_path / "rec").mkdir()
    (tmp_path / "base.yaml").write_text("estimator: {pixel_sigma_px: 0.5}\n")
    (tmp_path / "s.yaml").write_text("recordings: [{path: rec}, {scenario: default, duration_s: 3, "
                                     "seed: 1}]\nconfig: base.yaml\nset: {estimator.huber_k: 3}\n"
                                     "grid: {mode: [tags, tags+vo]}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(tmp_path / "s.yaml"), "--out", str(out), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "4 cells (2 recordings x 2 settings)"
    assert lines[1] == (f"rec/set0: tagvio run {tmp_path / 'rec'} --config {tmp_path / 'base.yaml'} "
                        f"--set estimator.huber_k=3 --set mode=tags --out {out}/cells/rec/set0/run")
    assert lines[5] == (f"default-3s-seed1/set1: tagvio simulate --scenario default --seed 1 --duration 3 "
                        f"--out {out}/recordings/default-3s-seed1 &&")
    assert lines[6].strip().startswith(f"tagvio run {out}/recordings/default-3s-seed1 --config ")
    assert not out.exists()


def test_the_progress_bar_is_one_line_over_cells() -> None:
    import io

    from tagvio.cli.sweep import SweepBar
    from tagvio.sweep.execute import SweepProgress

    stream = io.StringIO()
    bar = SweepBar(stream, enabled=True, width=8)
    bar(SweepProgress(total=8, done=2, failed=1, reused=0, running=2, elapsed_s=12.4, eta_s=None))
    bar(SweepProgress(total=8, done=4, failed=1, reused=1, running=2, elapsed_s=75.0, eta_s=3700.0))
    bar.close()
    first, second = stream.getvalue().split("\r")[1:]
    assert first == "[##......] 2/8 done (1 failed, 0 reused), 2 running, 0:12 elapsed, ~? left"
    assert second.rstrip("\n").rstrip() == \
        "[####....] 4/8 done (1 failed, 1 reused), 2 running, 1:15 elapsed, ~1:01:40 left"
    assert stream.getvalue().endswith("\n")
