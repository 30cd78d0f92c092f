"""One cell on a worker, without Ray: the run, its evaluation and report, cell.json written last."""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

import pytest

from tagvio.pipeline.runner import run
from tagvio.sweep.cell import (
    CELL_FILE,
    RECORDING_FILE,
    RUNNING_FILE,
    CellTask,
    cell_hash,
    materialize,
    pack_recording,
    recording_hash,
    run_cell,
    simulate_recording,
)
from tagvio.sweep.spec import load_sweep


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    tmp = tmp_path_factory.mktemp("cell")
    (tmp / "sweep.yaml").write_text("recordings: [{scenario: default, duration_s: 3, seed: 2}]\n"
                                    "grid: {estimator.batch_size: [5]}\nrpe_delta_m: 0.2\n")
    spec = load_sweep(tmp / "sweep.yaml")
    rec = spec.recordings[0]
    folder = simulate_recording(rec, str(tmp / "recordings" / rec.key), recording_hash(rec))
    return tmp, spec, Path(folder)


def _task(tmp: Path, spec, name: str) -> CellTask:  # type: ignore[no-untyped-def]
    cell = spec.cells[0]
    return CellTask(cell.cell_id, str(tmp / name), cell.recording.label, cell.recording.seed,
                    cell.setting.label, cell.setting.index, cell.config,
                    cell_hash(cell, recording_hash(cell.recording)), rpe_delta_m=spec.rpe_delta_m)


def test_a_cell_is_what_tagvio_run_writes_and_its_evaluation(simulated) -> None:  # type: ignore[no-untyped-def]
    tmp, spec, folder = simulated
    assert json.loads((folder / RECORDING_FILE).read_text())["seed"] == 2
    rec = spec.recordings[0]
    assert simulate_recording(rec, str(folder), recording_hash(rec)) == str(folder)  # made once
    task = _task(tmp, spec, "cell")
    record = run_cell(task, str(folder))
    assert record["status"] == "ok" and record["error"] is None and record["attempts"] == 1
    assert json.loads((tmp / "cell" / CELL_FILE).read_text()) == json.loads(json.dumps(record))
    assert not (tmp / "cell" / RUNNING_FILE).exists()
    direct = run(folder, tmp / "direct", spec.cells[0].config)
    assert record["ate_rmse_m"] == direct.ate_rmse_m < 0.01
    assert record["reprojection_rms_px"] == direct.summary["reprojection_rms_px"]
    assert 0 < record["rpe_rmse_m"] < 0.02
    assert Path(record["report"]).is_file() and "<img" in Path(record["report"]).read_text()


def test_a_failing_cell_is_recorded_with_its_error(simulated, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, spec, _ = simulated
    (tmp_path / "empty").mkdir()
    record = run_cell(_task(tmp_path, spec, "bad"), str(tmp_path / "empty"))
    assert record["status"] == "failed" and record["ate_rmse_m"] is None
    assert "empty" in record["error"]
    assert json.loads((tmp_path / "bad" / CELL_FILE).read_text())["status"] == "failed"


def test_the_content_hash_follows_inputs_and_configuration(simulated) -> None:  # type: ignore[no-untyped-def]
    _, spec, _ = simulated
    cell, rec = spec.cells[0], spec.recordings[0]
    h = cell_hash(cell, recording_hash(rec))
    assert cell_hash(cell, recording_hash(rec)) == h
    assert cell_hash(replace(cell, config=cell.config.with_settings(["estimator.batch_size=6"])),
                     recording_hash(rec)) != h
    assert recording_hash(replace(rec, seed=3)) != recording_hash(rec)


def test_a_recording_packed_for_a_worker_without_the_path(  # type: ignore[no-untyped-def]
        simulated, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _, _, folder = simulated
    (tmp_path / "worker_tmp").mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp_path / "worker_tmp"))
    tempfile.tempdir = None  # read TMPDIR again
    try:
        payload = pack_recording(folder)
        assert materialize(str(folder), payload) == str(folder)  # this machine has it
        gone = str(tmp_path / "elsewhere" / folder.name)
        local = Path(materialize(gone, payload))
        assert local.is_relative_to(tmp_path / "worker_tmp") and local.name == folder.name
        imu = Path("mav0") / "imu0" / "data.csv"
        assert (local / imu).read_bytes() == (folder / imu).read_bytes()
        assert materialize(gone, payload) == str(local)  # unpacked once
    finally:
        tempfile.tempdir = None
