"""Camera intrinsics estimated by the full batch on the simulator's tags scene: a calibration a
few percent off is recovered (errors against the simulator's true camera)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.intrinsics import camera_at, intrinsics_names, intrinsics_vector
from tagvio.io.calibration import SensorRig
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, run_mhe

SIGMA = 0.3  # the simulator's detection noise (px)
DEFAULT = Path(__file__).parents[2] / "src" / "tagvio" / "sim" / "scenarios" / "default.yaml"
EQUI = ("{name: cam0, preset: euroc_cam0, rate_hz: 20.0, distortion_model: equidistant, "
        "distortion_coefficients: [-0.01, 0.02, -0.005, 0.001]}")


def _recording(model: str, tmp_path: Path) -> Recording:
    if model == "radtan":
        return generate(load_scenario("default"), seed=1, duration_s=5.0)
    text = DEFAULT.read_text()
    line = "  - {name: cam0, preset: euroc_cam0, rate_hz: 20.0}"
    assert line in text
    path = tmp_path / "equi.yaml"
    path.write_text(text.replace(line, "  - " + EQUI))
    return generate(load_scenario(str(path)), seed=1, duration_s=5.0)


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_full_batch_recovers_intrinsics_a_few_percent_off(model: str, tmp_path: Path) -> None:
    """fx, fy, cx, cy 2-3 % off and the distortion scaled by 0.8 plus an offset. Measured, 5 s of
    the default scene (EuRoC's cam0, radtan; the same camera with equidistant coefficients): with
    the start as a constant calibration the corners reproject at 5 px RMS and the ATE is ~180 mm
    (6 s, radtan); estimated, fx, fy, cx, cy within 0.24 px, the projection over the image within
    0.42 / 0.34 px of the true one (47.8 / 22.4 px at the start), the corners at the noise
    (sqrt(2) sigma = 0.42 px), ATE 0.66 / 0.70 mm. The radtan
    coefficients come back one by one (k1 within 6e-5); the equidistant k2..k4 trade off against
    each other over an 80-degree field of view, so their projection is what is checked."""
    rec = _recording(model, tmp_path)
    cal = rec.rig.cameras[0]
    assert cal.camera.distortion == model
    truth = intrinsics_vector(cal.camera)
    start = truth.copy()
    start[:4] *= np.array([1.03, 0.97, 1.02, 0.98])
    start[4:] = 0.8 * start[4:] + np.array([0.01, -0.005, 5e-4, -5e-4])
    rig = SensorRig(rec.rig.imu, (replace(cal, camera=camera_at(cal.camera, start)),))
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, estimate_intrinsics=("cam0",))
    batch = run_full_batch(rig, rec.tag_map, rec.imu, frames_from(rec.tag_detections), cfg)
    got = batch.static.intrinsics["cam0"]
    err = got - truth
    ate = float(np.sqrt(np.mean(position_errors(batch.states, rec.pose_at) ** 2)))
    print(model, ", ".join(f"{n} {e:+.3g}" for n, e in zip(intrinsics_names(cal.camera), err)),
          f"ATE {ate * 1e3:.2f} mm, corners {batch.reprojection_rms_px:.3f} px")
    assert batch.converged
    assert np.all(np.abs(start[:4] - truth[:4]) > 4.0)  # 5 to 14 px off at the start
    assert np.all(np.abs(err[:4]) < 0.5)  # px
    # the projection over the image: the rays of a pixel grid of the true camera
    grid = np.stack(np.meshgrid(np.linspace(20, 731, 12), np.linspace(20, 459, 8)), -1).reshape(-1, 2)
    rays = cal.camera.unproject(grid)
    off_start = np.linalg.norm(camera_at(cal.camera, start).project(rays)[0] - grid, axis=1).max()
    off = np.linalg.norm(camera_at(cal.camera, got).project(rays)[0] - grid, axis=1).max()
    print(f"  largest pixel error over the image: {off_start:.1f} px at the start, {off:.3f} px estimated")
    assert off_start > 20.0 and off < 0.6
    if model == "radtan":  # its coefficients are observable one by one
        assert np.all(np.abs(err[4:]) < 0.1 * np.abs(start[4:] - truth[4:]) + 1e-4)
    assert batch.reprojection_rms_px == pytest.approx(np.sqrt(2) * SIGMA, rel=0.1)
    assert ate < 1.0e-3


def test_mhe_estimates_intrinsics_through_marginalization() -> None:
    """The moving horizon estimator with the block in its window (a static parameter linked to
    every marginal prior): the same start converges, within 3 sigma of its own covariance.
    Measured, 4 s: fx, fy, cx, cy within 0.42 px (sigmas 0.19-0.29 px; 1.8 sigma at most), ATE
    1.8 mm, the first second at the wrong calibration included (2.2 mm when the states observing
    the young block settle for static_settle_s instead of extrinsic_settle_s)."""
    rec = generate(load_scenario("default"), seed=1, duration_s=4.0)
    cal = rec.rig.cameras[0]
    truth = intrinsics_vector(cal.camera)
    start = truth.copy()
    start[:4] *= np.array([1.03, 0.97, 1.02, 0.98])
    start[4:] = 0.8 * start[4:] + np.array([0.01, -0.005, 5e-4, -5e-4])
    rig = SensorRig(rec.rig.imu, (replace(cal, camera=camera_at(cal.camera, start)),))
    est = MovingHorizonEstimator(rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA,
                                                                   estimate_intrinsics=("cam0",)))
    states, _ = run_mhe(est, rec.imu, frames_from(rec.tag_detections))
    err = est.static_parameters().intrinsics["cam0"] - truth
    sig = np.sqrt(np.diag(est.covariance_static()["intrinsics:cam0"]))
    ate = float(np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)))
    print("MHE", np.round(err, 5), "sigma", np.round(sig, 5), f"ATE {ate * 1e3:.2f} mm")
    assert est.counts.get("divergences", 0) == 0 and len(states) >= 70
    assert np.all(np.abs(err[:4]) < 1.0) and np.all(sig[:4] < 0.5)  # px; 5 to 14 px at the start
    assert np.all(np.abs(err) < 3.0 * sig)
    assert ate < 5e-3
