"""The estimator on tags detected in the simulator's rendered images (AprilTag 3 detector, image
noise, blur, vignetting) instead of its exact projections: 5 s at 20 Hz. Here the MHE (N = 8) is
within 1.2x of the full batch (measured 1.05 vs 0.95 mm)."""

from __future__ import annotations

import numpy as np

from tagvio.estimator import EstimatorConfig, FrameMeasurements, run_full_batch
from tagvio.frontend.tags import TagDetector
from tagvio.sim.recording import generate
from tagvio.sim.scenario import load_scenario

from ._helpers import position_errors


def test_mhe_and_batch_on_detections_from_rendered_images() -> None:
    rec = generate(load_scenario("default"), seed=6, duration_s=5.0)
    det = TagDetector(families=("tag36h11", "tag25h9"))
    frames = []
    for t in rec.frame_times_ns["cam0"]:
        msg = det.detect(rec.render("cam0", int(t)), int(t), "cam0")
        frames.append(FrameMeasurements(int(t), {"cam0": msg}))
    assert np.median([len(f.tags["cam0"].detections) for f in frames]) >= 15
    b = run_full_batch(rec.rig, rec.tag_map, rec.imu, frames, EstimatorConfig(pixel_sigma_px=0.1))
    ate_batch = float(np.sqrt(np.mean(position_errors(b.states, rec.pose_at) ** 2)))
    ate_mhe = float(np.sqrt(np.mean(position_errors(b.mhe_states, rec.pose_at) ** 2)))
    print(
        f"rendered: {len(b.states)} states, batch reprojection RMS {b.reprojection_rms_px:.3f} px, "
        f"ATE batch {ate_batch * 1e3:.2f} mm, MHE {ate_mhe * 1e3:.2f} mm"
    )
    assert len(b.states) >= len(frames) - 8
    assert b.reprojection_rms_px < 0.3
    assert ate_batch < 3e-3
    assert ate_mhe <= 1.2 * ate_batch
