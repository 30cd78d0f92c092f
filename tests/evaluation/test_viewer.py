"""A run folder as a Rerun scene: every file drawn where the run's world puts it, the ground truth
brought into that world, and the recording written by ``tagvio view --save``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eval_synth import G_DEFAULT, make_pair
from run_synth import make_run

from tagvio.errors import TagvioError
from tagvio.evaluation import evaluate_trajectories
from tagvio.evaluation.run_folder import read_ply_points, read_run_folder
from tagvio.evaluation.viewer import require_rerun, scene_of_run, send_scene
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.calibration import CameraCalibration
from tagvio.io.kalibr import write_kalibr_camchain
from tagvio.io.tagmap import TagMap, TagSpec, write_tag_map
from tagvio.io.trajectory import read_trajectory, write_trajectory

rr = pytest.importorskip("rerun", reason="the optional viewer (pip install 'tagvio[viz]')")


def _run_folder(tmp_path: Path) -> tuple[Path, Any, Any]:
    """make_run's folder with an estimate in another world (G_DEFAULT from the reference's), a
    tag map of the run and its calibration."""
    d, _ = make_run(tmp_path, "run")
    est, ref = make_pair(n=400, seed=3, sigma_p=0.005, sigma_r=0.002, G=G_DEFAULT)
    write_trajectory(tmp_path / "gt.csv", ref, "euroc")
    write_trajectory(d / "trajectory.tum", est, "tum")
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.5]
    write_tag_map(d / "tags_estimated.yaml", TagMap((TagSpec("tag36h11", 7, 0.2, T),)))
    T_b_c = np.eye(4)
    T_b_c[:3, 3] = [0.05, 0.0, 0.01]
    cam = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 0.0002, 0.00002))
    write_kalibr_camchain(d / "calibration.yaml", [CameraCalibration("cam0", cam, T_b_c)])
    return d, est, ref


def test_scene_holds_every_file_in_the_runs_world(tmp_path: Path) -> None:
    d, est, ref = _run_folder(tmp_path)
    run = read_run_folder(d)
    scene = scene_of_run(run)
    np.testing.assert_array_equal(scene.t_ns, est.t_ns)
    np.testing.assert_allclose(scene.T_w_b[:, :3, 3], est.p)
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(scene.T_w_b[:, :3, :3], Rotation.from_quat(est.q_xyzw).as_matrix(), atol=1e-12)
    # the ground truth is drawn in the estimate's world: G maps it there (up to the alignment's error)
    assert scene.reference_p is not None
    truth_in_est = ref.p @ G_DEFAULT[:3, :3].T + G_DEFAULT[:3, 3]
    assert np.max(np.linalg.norm(scene.reference_p - truth_in_est, axis=1)) < 5e-3
    assert np.min(np.linalg.norm(ref.p - truth_in_est, axis=1)) > 1.0  # really another frame
    # the error over time is the ATE's
    ev = evaluate_trajectories(est, read_trajectory(tmp_path / "gt.csv"))
    assert scene.error_m is not None and scene.error_t_ns is not None
    assert np.sqrt(np.mean(scene.error_m**2)) == pytest.approx(ev.ate.trans.rmse, rel=1e-12)
    np.testing.assert_array_equal(scene.error_t_ns, ev.association.t_est_ns)
    np.testing.assert_allclose(scene.map_points, read_ply_points(d / "map.ply"))
    assert [n for n, _ in scene.tags] == ["tag36h11:7"]
    np.testing.assert_allclose(scene.tags[0][1][0], [0.9, 1.9, 0.5])  # bottom-left corner
    (cam,) = scene.cameras
    assert (cam.name, cam.width, cam.height, cam.fx) == ("cam0", 752, 480, 458.0)
    np.testing.assert_allclose(cam.T_b_c[:3, 3], [0.05, 0.0, 0.01], atol=1e-12)
    assert set(scene.timing_ms) == {"frontend", "build", "optimization", "marginalization", "total"}
    assert scene.timing_t_ns is not None and len(scene.timing_t_ns) == len(scene.timing_ms["total"])


class _Recorder:
    def __init__(self) -> None:
        self.logged: list[tuple[str, str, bool]] = []
        self.columns: dict[str, int] = {}

    def log(self, entity_path: str, entity: Any, *, static: bool = False) -> None:
        self.logged.append((entity_path, type(entity).__name__, static))

    def send_columns(self, entity_path: str, indexes: Any, columns: Any) -> None:
        (index,) = indexes
        self.columns[entity_path] = len(index.as_arrow_array())


def test_send_scene_logs_geometry_once_and_poses_over_time(tmp_path: Path) -> None:
    d, est, _ = _run_folder(tmp_path)
    scene = scene_of_run(read_run_folder(d))
    rec = _Recorder()
    send_scene(scene, rec)
    kinds = {(p, k) for p, k, static in rec.logged if static}
    assert {("world/estimate", "LineStrips3D"), ("world/online", "LineStrips3D"),
            ("world/ground_truth", "LineStrips3D"), ("world/map_points", "Points3D"),
            ("world/tags", "LineStrips3D"), ("world/body/cam0", "Transform3D"),
            ("world/body/cam0", "Pinhole")} <= kinds
    assert all(static for _, _, static in rec.logged)  # everything time-varying goes by columns
    assert rec.columns["world/body"] == len(est)
    assert rec.columns["error/position_m"] == len(scene.error_m)  # type: ignore[arg-type]
    assert rec.columns["timing/total_ms"] == len(scene.timing_ms["total"])


def test_view_saves_a_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tagvio.cli.main import main

    d, est, _ = _run_folder(tmp_path)
    out = tmp_path / "view" / "run.rrd"
    assert main(["view", str(d), "--save", str(out)]) == 0
    data = out.read_bytes()
    assert data[:4] == b"RRF2" and len(data) > 20_000  # Rerun's file header, and the run's data
    assert f"wrote {out} ({len(est)} states)" in capsys.readouterr().out


def test_without_rerun_the_error_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(TagvioError, match=r"pip install 'tagvio\[viz\]'"):
        require_rerun()
