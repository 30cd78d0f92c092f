"""The full batch's second stage (tagvio.estimator.batch_refit) on the simulator: gross outlier
detections left out (exactly those), and without outliers the plain least-squares fit of the
corners (its corner RMS at most the robust first stage's)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator import EstimatorConfig, run_full_batch
from tagvio.io.records import TagDetectionsMessage
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors

SIGMA = 0.3  # the simulator's detection noise (px)
SHIFT = np.array([30.0, 0.0])  # the injected gross error of a detection (px)


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=1, duration_s=4.0)


def _ate(states: list, rec: Recording) -> float:  # type: ignore[type-arg]
    return float(np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)))


Moved = list[tuple[int, np.ndarray]]


def _with_outliers(rec: Recording) -> tuple[dict[str, list[TagDetectionsMessage]], Moved]:
    """The recording's detections with the first detection of 3 images moved by ``SHIFT``."""
    td = {c: list(m) for c, m in rec.tag_detections.items()}
    cam = sorted(td)[0]
    moved = []
    for j in (20, 50, 80):
        m = td[cam][j]
        d = dataclasses.replace(m.detections[0], corners=m.detections[0].corners + SHIFT)
        td[cam][j] = dataclasses.replace(m, detections=(d, *m.detections[1:]))
        moved.append((int(m.t_ns), d.corners))
    return td, moved


def test_gross_outliers_are_left_out_and_the_fit_is_no_worse(rec: Recording) -> None:
    td, moved = _with_outliers(rec)
    frames = frames_from(td)
    # today's batch: the robust fit only (the second stage as the first: same Huber, no rejection)
    robust = run_full_batch(rec.rig, rec.tag_map, rec.imu, frames,
                            EstimatorConfig(pixel_sigma_px=SIGMA, batch_size=50, batch_huber_k=2.0,
                                            batch_outlier_px=None))
    batch = run_full_batch(rec.rig, rec.tag_map, rec.imu, frames,
                           EstimatorConfig(pixel_sigma_px=SIGMA, batch_size=50, batch_outlier_px=10.0))
    assert robust.counts["batch_detections_rejected"] == 0
    assert batch.counts["batch_detections_rejected"] == 3
    got = sorted((t, uv.tolist()) for t, uv in batch.rejected_detections)
    assert got == sorted((t, uv.tolist()) for t, uv in moved)
    assert batch.converged and batch.stop_reason == "converged"
    ate, ate_robust = _ate(batch.states, rec), _ate(robust.states, rec)
    assert ate <= ate_robust  # measured 0.52 mm vs 0.60 mm
    # the first stage saw the outliers (its RMS over all corners), the second fits the rest
    assert batch.stage1_reprojection_rms_px > 1.0
    assert batch.reprojection_rms_px == pytest.approx(np.sqrt(2) * SIGMA, rel=0.1)
    assert batch.final_error <= batch.initial_error


def test_without_outliers_the_second_stage_is_the_least_squares_optimum(rec: Recording) -> None:
    """Plain least squares minimizes the sum of squared corner errors (with the IMU's terms): the
    corner RMS at its optimum is at most the robust stage's, nothing is left out."""
    batch = run_full_batch(rec.rig, rec.tag_map, rec.imu, frames_from(rec.tag_detections),
                           EstimatorConfig(pixel_sigma_px=SIGMA, batch_size=50))
    assert batch.counts["batch_detections_rejected"] == 0 and batch.rejected_detections == ()
    assert batch.reprojection_rms_px <= batch.stage1_reprojection_rms_px
    assert batch.stage1_converged and batch.converged
    assert batch.stage1_iterations >= 1 and batch.iterations >= 1
    assert np.isfinite(batch.stage1_final_error) and batch.final_error <= batch.initial_error


@pytest.mark.parametrize("key, value, message", [
    ("batch_huber_k", 0.0, "estimator.batch_huber_k must be a positive number or null, got 0.0"),
    ("batch_outlier_px", -1.0, "estimator.batch_outlier_px must be a positive number or null, got -1.0"),
    ("batch_outlier_px", float("nan"),
     "estimator.batch_outlier_px must be a positive number or null, got nan"),
])
def test_bad_second_stage_keys_are_named(key: str, value: float, message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        EstimatorConfig(**{key: value})
    assert str(exc.value) == message


def test_the_second_stage_keys_default_to_least_squares_and_10_px() -> None:
    cfg = EstimatorConfig()
    assert cfg.batch_huber_k is None and cfg.batch_outlier_px == 10.0
