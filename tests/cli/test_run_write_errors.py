"""``tagvio run`` with outputs it cannot write: a file where the folder should be, a folder it may
not create, a file system that fills up during the run. One line naming the file and what to do,
exit code 1, no traceback, and ``summary.json`` not left at ``running``."""

from __future__ import annotations

import errno
import json
import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tagvio.cli.main import main
from tagvio.io import trajectory
from tagvio.pipeline import outputs

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.fixture(scope="module")
def sim5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 s of the default scenario with the simulator's detections (no images)."""
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "default5"
    simulate(load_scenario("default"), out, duration_s=5.0, seed=5, render=False)
    return out


def test_an_output_folder_under_a_file(sim5: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "run"
    assert main(["run", str(sim5), "--out", str(out)]) == 1
    assert capsys.readouterr().err == (f"tagvio run: error: {out}: a part of this path is a file, not a "
                                       "folder; choose another --out\n")


def test_an_output_folder_that_may_not_be_created(sim5: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = Path("/sys/tagvio-test-run")  # sysfs: no folder can be made there, not even by root
    if out.exists() or not Path("/sys/kernel").is_dir():
        pytest.skip("needs a Linux /sys")
    assert main(["run", str(sim5), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"tagvio run: error: {out}: cannot write (") and err.count("\n") == 1
    assert err.endswith("); choose an --out folder this user can write\n")


def test_a_file_system_filling_up_during_the_run(sim5: Path, tmp_path: Path) -> None:
    """A real write error in the middle of the run: file sizes limited to 32 KiB (RLIMIT_FSIZE:
    Python ignores SIGXFSZ, the write fails with EFBIG), which states.csv passes after ~80 states
    while summary.json stays below it."""
    out = tmp_path / "run"
    limit = 32 * 1024

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = subprocess.run(
        [sys.executable, "-m", "tagvio.cli.main", "run", str(sim5), "--out", str(out), "--quiet"],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(SRC)}, preexec_fn=small_files,
        timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith(f"tagvio run: error: {out}/")
    assert ("cannot write (File too large); free space on that file system or choose another --out"
            in proc.stderr)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "cannot write (File too large)" in s["reason"]
    assert 0 < s["states"] < 100


class _FullDisk:
    """From the ``after``-th pose on, every trajectory line and every new file fails with ENOSPC,
    as on a file system that has filled up (existing blocks can still be overwritten)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, after: int) -> None:
        self.poses = 0
        self.full = False
        append = trajectory.TrajectoryWriter.append
        write_json = outputs.write_json_atomic

        def full_append(writer: Any, *args: Any) -> None:
            self.poses += 1
            if self.poses > after:
                self.full = True
            if self.full:
                raise OSError(errno.ENOSPC, "No space left on device")
            append(writer, *args)

        def full_write_json(path: Any, data: Any) -> None:
            if self.full:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
            write_json(path, data)

        monkeypatch.setattr(trajectory.TrajectoryWriter, "append", full_append)
        monkeypatch.setattr(outputs, "write_json_atomic", full_write_json)


def test_a_full_disk_leaves_a_short_failed_summary(sim5: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    _FullDisk(monkeypatch, after=30)
    out = tmp_path / "run"
    assert main(["run", str(sim5), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tagvio run: error: ") and err.count("\n") == 1
    assert "cannot write (No space left on device); free space on that file system or choose another --out" \
        in err
    s = json.loads((out / "summary.json").read_text())  # a full summary needs new blocks: shortened in place
    assert s["status"] == "failed" and "No space left on device" in s["reason"]
    assert s["notes"] == ["summary.json shortened: the full summary could not be written"]
    assert s["states"] + s["online_states"] == 30  # the poses written before the disk filled up
