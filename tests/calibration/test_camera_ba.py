"""Camera-only calibration: against OpenCV's calibrateCamera on EuRoC's real AprilGrid detections,
against the simulator's truth (within 3 sigma), and from a bad start (the same result)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.calibration.camera_ba import solve_cameras
from tagvio.calibration.start import start_cameras
from tagvio.calibration.views import TargetView, target_views
from tagvio.estimator.types import FrameMeasurements
from tagvio.geometry.lie import se3_exp, se3_log
from tagvio.io.euroc import EurocDataset
from tagvio.io.tagmap import read_tag_map

from ._scenes import frames_of, grid_map, sim_recording


def _real_views(root: Path) -> dict[str, list[TargetView]]:
    ds = EurocDataset.open(root)
    frames: dict[int, dict] = {}
    for cam in ("cam0", "cam1"):
        for m in ds.tag_detections(cam) or []:
            frames.setdefault(m.t_ns, {})[cam] = m
    fms = [FrameMeasurements(t_ns=t, tags=d) for t, d in frames.items()]
    return target_views(fms, read_tag_map(root / "tags.yaml"), ("cam0", "cam1"))


def _opencv(views: list[TargetView], K=None, dist=None):  # type: ignore[no-untyped-def]
    import cv2

    obj = [v.P_t.astype(np.float32) for v in views]
    img = [v.uv.reshape(-1, 1, 2).astype(np.float32) for v in views]
    flags = cv2.CALIB_FIX_K3 | (cv2.CALIB_USE_INTRINSIC_GUESS if K is not None else 0)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-14)
    out = cv2.calibrateCameraExtended(obj, img, (752, 480), K, dist, flags=flags, criteria=crit)
    return out[0], out[1], out[2].ravel(), out[5].ravel()


@pytest.mark.parametrize("camera", ["cam0", "cam1"])
def test_agrees_with_opencv_on_real_detections(cam_april_tags: Path, camera: str) -> None:
    """Same detections, same cost: fx, fy, cx, cy within 0.1 px, RMS within 0.005 px, standard
    deviations within 2 %. cam0 against OpenCV started from nothing; on cam1's 30 views OpenCV from
    nothing ends in a wrong minimum (RMS 1.57 px, fx 2973), so there it gets our start."""
    views = {camera: _real_views(cam_april_tags)[camera]}
    st = start_cameras(views, {camera: (752, 480)}, {camera: "radtan"})
    sol = solve_cameras(st.views, st.cameras, st.T_c_c0, st.T_c0_t, outlier_k=None)
    start = st.cameras[camera]
    K, dist = (None, None) if camera == "cam0" else (start.K.copy(), np.r_[start.dist_coeffs, 0.0])
    rms, K, dist, std = _opencv(views[camera], K, dist)
    cam = sol.cameras[camera]
    assert np.allclose([cam.fx, cam.fy, cam.cx, cam.cy], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], atol=0.1)
    assert np.allclose(cam.dist_coeffs, dist[:4], atol=1e-4)
    assert abs(sol.rms_px[camera] - rms) < 0.005
    assert np.allclose(sol.std[camera]["intrinsics"], std[:8], rtol=0.02)


def _sim_solution(bad_start: bool):  # type: ignore[no-untyped-def]
    rec = sim_recording(4.0)
    names = ("cam0", "cam1")
    views = target_views(frames_of(rec), grid_map(), names)
    st = start_cameras(views, {c: (752, 480) for c in names}, {c: "radtan" for c in names})
    cams, T_c_c0 = dict(st.cameras), dict(st.T_c_c0)
    if bad_start:  # focal length 10 % off, principal point 20 px off, extrinsics 5 cm / 10 deg off
        for c in names:
            p = cams[c].as_params()
            p[:2] *= 1.1
            p[2:4] += 20.0
            cams[c] = cams[c].with_params(p)
        T_c_c0["cam1"] = (
            se3_exp(np.r_[np.radians(10.0) * np.array([0.6, 0.0, 0.8]), 0.0, 0.05, 0.0]) @ T_c_c0["cam1"]
        )
    return rec, solve_cameras(st.views, cams, T_c_c0, st.T_c0_t)


def test_simulated_stereo_within_three_sigma_and_bad_start() -> None:
    rec, sol = _sim_solution(False)
    truth = {c.name: c for c in rec.scenario.cameras}
    for c in ("cam0", "cam1"):
        err = sol.cameras[c].as_params() - truth[c].camera.as_params()
        assert np.all(np.abs(err) < 3.0 * sol.std[c]["intrinsics"]), (c, err / sol.std[c]["intrinsics"])
    T_true = np.linalg.inv(truth["cam1"].T_b_c) @ truth["cam0"].T_b_c  # T_c1_c0
    xi = se3_log(sol.T_c_c0["cam1"] @ np.linalg.inv(T_true))  # left perturbation, the fit's
    assert np.all(np.abs(xi) < 3.0 * sol.std["cam1"]["T_c_c0"]), xi / sol.std["cam1"]["T_c_c0"]
    assert 0.25 < sol.sigma_px < 0.35  # the simulator's corner noise: 0.3 px
    _, bad = _sim_solution(True)
    for c in ("cam0", "cam1"):
        assert np.allclose(
            bad.cameras[c].as_params(),
            sol.cameras[c].as_params(),
            atol=1e-3 * sol.std[c]["intrinsics"],
            rtol=0,
        )
    assert np.allclose(bad.T_c_c0["cam1"], sol.T_c_c0["cam1"], atol=1e-7)


def test_equidistant_camera_from_nothing() -> None:
    """A fisheye-like camera (equidistant, Kalibr's pinhole-equi) seen by the simulator: from zero
    coefficients, the intrinsics within 3 sigma of the truth."""
    import dataclasses

    from tagvio.geometry.camera import PinholeCamera
    from tagvio.sim import generate, load_scenario

    sc = load_scenario("calib-aprilgrid")
    cam = PinholeCamera(752, 480, 330.0, 331.0, 376.0, 240.0, "equidistant", (0.02, -0.01, 0.004, -0.001))
    sc = dataclasses.replace(sc, cameras=(dataclasses.replace(sc.cameras[0], camera=cam),))
    rec = generate(sc, seed=3, duration_s=3.0)
    views = target_views(frames_of(rec), grid_map(), ("cam0",))
    st = start_cameras(views, {"cam0": (752, 480)}, {"cam0": "equidistant"})
    sol = solve_cameras(st.views, st.cameras, st.T_c_c0, st.T_c0_t)
    err = sol.cameras["cam0"].as_params() - cam.as_params()
    assert np.all(np.abs(err) < 3.0 * sol.std["cam0"]["intrinsics"]), err / sol.std["cam0"]["intrinsics"]
