"""gtsam's built-in corner factors (estimator.corner_builtin) against the fused Python factor:
the same whitened cost and the same solution of a small window (also after a marginalization),
and the switch taking each case to the factor that expresses it."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from tagvio.estimator.corner_builtin import (
    builtin_blocker,
    fused_equivalent,
    make_corner_factors,
)
from tagvio.estimator.factor_seam import corner_errors_px
from tagvio.estimator.keys import E, X
from tagvio.estimator.tag_factor import TagCornerFactorData, TimeOffsetTerm, corner_points_w
from tagvio.estimator.window import Window
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

RADTAN = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5))
NONE = PinholeCamera(640, 480, 400.0, 401.0, 320.0, 240.0)
EQUI = PinholeCamera(752, 480, 460.0, 459.0, 370.0, 250.0, "equidistant", (0.01, -0.003, 0.002, -0.0005))
T_B_C = se3_exp(np.r_[0.02, -0.01, 0.03, 0.05, 0.01, -0.02])
CAMERAS = [RADTAN, NONE, EQUI]
IDS = ["radtan", "none", "equidistant"]


def _tags(rng: np.random.Generator, T_w_c: np.ndarray) -> list[np.ndarray]:
    tags = []
    for k in range(4):
        T_c_t = se3_exp(np.r_[np.pi + rng.normal(0, 0.2), rng.normal(0, 0.2), 0.0, 0.0, 0.0, 0.0])
        T_c_t[:3, 3] = [0.3 * (k % 2) - 0.15, 0.25 * (k // 2) - 0.1, 1.5 + 0.1 * k]
        tags.append(T_w_c @ T_c_t)
    return tags


def _data(camera: PinholeCamera, tags: list[np.ndarray], T_w_b: np.ndarray, pose_key: int,
          rng: np.random.Generator, outlier: bool = True) -> TagCornerFactorData:
    P = np.concatenate([tag_corners(0.16)] * len(tags))
    slot = np.repeat(np.arange(len(tags)), 4)
    d0 = TagCornerFactorData(camera, np.zeros((len(P), 2)), P, slot, tuple(tags), (None,) * len(tags),
                             T_B_C, None, pose_key)
    T_c_w = np.linalg.inv(T_w_b @ T_B_C)
    uv, _ = camera.project(corner_points_w(d0, tags) @ T_c_w[:3, :3].T + T_c_w[:3, 3])
    uv = uv + rng.normal(0, 0.7, uv.shape)
    if outlier:
        uv[3] += [9.0, -4.0]  # beyond the Huber threshold
    return dataclasses.replace(d0, uv=uv)


def _iso(n: int, sigma: float) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Isotropic.Sigma(n, sigma)


def _cost(m: object, values: gtsam.Values) -> float:
    return float(sum(f.error(values) for f in m.factors))  # type: ignore[attr-defined]


@pytest.mark.parametrize("camera", CAMERAS, ids=IDS)
def test_builtin_cost_equals_the_fused_factor(camera: PinholeCamera) -> None:
    rng = np.random.default_rng(3)
    T_w_b = se3_exp(np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3)])
    data = _data(camera, _tags(rng, T_w_b @ T_B_C), T_w_b, X(0), rng)
    fused = make_corner_factors(data, 0.8, 2.0, "fused")
    built = make_corner_factors(data, 0.8, 2.0, "builtin")
    assert (fused.backend, built.backend) == ("fused", "builtin")
    assert len(built.factors) == 2 * data.n_corners and len(built.owned) == data.n_corners
    assert built.constrained_keys == frozenset([X(0)]) == fused.keys
    for _ in range(4):
        vals = gtsam.Values(built.owned_values)
        vals.insert(X(0), gtsam.Pose3(T_w_b @ se3_exp(rng.normal(0, 0.01, 6))))
        e_f, e_b = _cost(fused, vals), _cost(built, vals)
        assert e_f > 5.0  # Huber corners among them
        assert e_b == pytest.approx(e_f, rel=1e-12)
        # the linearized systems agree on the pose once the (fixed) points are eliminated
        lin_f = fused.factor.linearize(vals)
        g = gtsam.NonlinearFactorGraph()
        for f in built.factors:
            g.add(f)
        order = gtsam.Ordering([*built.owned, X(0)])
        bn_b = g.linearize(vals).eliminateSequential(order)
        gf = gtsam.GaussianFactorGraph()
        gf.add(lin_f)
        step_f = gf.optimize().at(X(0))
        np.testing.assert_allclose(bn_b.optimize().at(X(0)), step_f, rtol=1e-9, atol=1e-13)
    # the statistics read the same corner data
    np.testing.assert_array_equal(corner_errors_px(built.stats, None, T_w_b),  # type: ignore[arg-type]
                                  corner_errors_px(data, None, T_w_b))


def _window(camera: PinholeCamera, backend: str, seed: int = 1,
            extrinsic: bool = False) -> tuple[Window, list[np.ndarray]]:
    """Three poses, odometry between them, a prior on the first, corners seen from each (with
    ``extrinsic``: T_b_c a variable under a prior)."""
    rng = np.random.default_rng(seed)
    truth = [se3_exp(np.r_[0.0, 0.0, 0.0, 0.05 * i, 0.0, 0.0]) for i in range(3)]
    tags = _tags(rng, truth[0] @ T_B_C)
    w = Window(max_iterations=10)
    vals = gtsam.Values()
    for i, T in enumerate(truth):
        vals.insert(X(i), gtsam.Pose3(T @ se3_exp(rng.normal(0, 0.01, 6))))
    w.insert(vals)
    w.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(truth[0]), _iso(6, 0.05)), "prior")
    for i in range(1, 3):
        rel = gtsam.Pose3(np.linalg.inv(truth[i - 1]) @ truth[i])
        w.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), rel, _iso(6, 0.02)), "motion")
    if extrinsic:
        ev = gtsam.Values()
        ev.insert(E(0), gtsam.Pose3(T_B_C @ se3_exp(rng.normal(0, 0.003, 6))))
        w.insert(ev)
        w.add(gtsam.PriorFactorPose3(E(0), gtsam.Pose3(T_B_C), _iso(6, 0.01)), "prior")
    for i, T in enumerate(truth):
        data = _data(camera, tags, T, X(i), rng, outlier=i == 1)
        if extrinsic:
            data = dataclasses.replace(data, extrinsic_key=E(0))
        w.add_measurement(make_corner_factors(data, 1.0, 2.0, backend), "tags")
    return w, truth


@pytest.mark.parametrize(("camera", "extrinsic"), [(RADTAN, False), (NONE, False), (EQUI, False),
                                                   (RADTAN, True), (EQUI, True)],
                         ids=["radtan", "none", "equidistant", "radtan-extrinsic", "equidistant-extrinsic"])
def test_builtin_window_solution_equals_the_fused_one(camera: PinholeCamera, extrinsic: bool) -> None:
    wf, truth = _window(camera, "fused", extrinsic=extrinsic)
    wb, _ = _window(camera, "builtin", extrinsic=extrinsic)
    assert all(r.extra for r in wb.tag_records()) and not any(r.extra for r in wf.tag_records())
    assert wb.values.size() == wf.values.size() + 3 * 16  # the owned corner points
    for w in (wf, wb):
        w.optimize(relative_tol=1e-14, model_tol=1e-14)
    for i in range(3):
        Tf, Tb = wf.values.atPose3(X(i)).matrix(), wb.values.atPose3(X(i)).matrix()
        np.testing.assert_allclose(Tb, Tf, atol=1e-9)
        assert np.linalg.norm(Tf[:3, 3] - truth[i][:3, 3]) < 2e-2  # a sane solution (16 noisy corners)
    assert wb.corner_rms_px(X(1)) == pytest.approx(wf.corner_rms_px(X(1)), abs=1e-6)  # poses to 1e-9
    # marginalization: the owned points leave with their state, the marginal is the same
    out_f, out_b = wf.marginalize([X(0)]), wb.marginalize([X(0)])
    assert len(out_b) == len(out_f) == 3  # prior, odometry, corners of X(0)
    assert wb.values.size() == wf.values.size() + 2 * 16
    assert [r.kind for r in wb.records].count("marginal") == [r.kind for r in wf.records].count("marginal")
    for w in (wf, wb):
        w.values.update(X(1), w.values.atPose3(X(1)).retract(np.full(6, 0.01)))
        w.optimize(relative_tol=1e-14, model_tol=1e-14)
    for k in [X(1), X(2)] + ([E(0)] if extrinsic else []):
        np.testing.assert_allclose(wb.values.atPose3(k).matrix(), wf.values.atPose3(k).matrix(), atol=1e-9)


def test_the_switch_takes_each_case_to_the_factor_that_expresses_it() -> None:
    rng = np.random.default_rng(0)
    T_w_b = np.eye(4)
    tags = _tags(rng, T_B_C)
    base = _data(RADTAN, tags, T_w_b, X(0), rng)
    assert builtin_blocker(base) is None
    k3 = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5, 0.02))
    cases = {
        "the camera-IMU time offset is estimated": dataclasses.replace(
            base, time_offset=TimeOffsetTerm(gtsam.symbol("d", 0), gtsam.symbol("v", 0), np.zeros(3))),
        "the intrinsics are estimated": dataclasses.replace(base, intrinsics_key=gtsam.symbol("k", 0)),
        "a tag pose is estimated": dataclasses.replace(
            base, tag_T_w_t=(None, *base.tag_T_w_t[1:]), tag_keys=(gtsam.symbol("t", 0), None, None, None)),
        "radtan with k3 (gtsam's Cal3DS2 has no k3)": dataclasses.replace(base, camera=k3),
    }
    for why, data in cases.items():
        assert builtin_blocker(data) == why
        m = make_corner_factors(data, 1.0, 2.0, "builtin")
        assert m.backend == "fused" and len(m.factors) == 1 and not m.owned
    built = make_corner_factors(base, 1.0, 2.0, "builtin")
    assert built.backend == "builtin"
    ext = make_corner_factors(dataclasses.replace(base, extrinsic_key=E(0)), 1.0, 2.0, "builtin")
    assert ext.backend == "builtin" and ext.constrained_keys == frozenset([X(0), E(0)])
    assert fused_equivalent(built, 1.0, 2.0).backend == "fused"
    assert make_corner_factors(base, 1.0, 2.0).backend == "fused"  # the default
    msg = r"corner factor backend must be one of \('fused', 'builtin'\), got 'c\+\+'"
    with pytest.raises(ValueError, match=msg):
        make_corner_factors(base, 1.0, 2.0, "c++")


@pytest.mark.parametrize("extrinsics", [(), ("cam0",)], ids=["fixed", "estimated-extrinsics"])
def test_mhe_with_builtin_corner_factors_gives_the_fused_estimates(extrinsics: tuple[str, ...]) -> None:
    from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator
    from tagvio.sim.recording import generate
    from tagvio.sim.scenario import load_scenario

    from ._helpers import frames_from, position_errors, run_mhe

    rec = generate(load_scenario("default"), seed=2, duration_s=2.0)
    frames = frames_from(rec.tag_detections)
    out = {}
    for backend in ("fused", "builtin"):
        cfg = EstimatorConfig(pixel_sigma_px=0.3, estimate_extrinsics=extrinsics, corner_factors=backend)
        est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
        states, _ = run_mhe(est, rec.imu, frames)
        out[backend] = (states, est.static_parameters().T_b_c["cam0"], dict(est.counts))
    (sf, ef, cf), (sb, eb, cb) = out["fused"], out["builtin"]
    assert cb["corner_factors_builtin"] > 30 and "corner_factors_builtin" not in cf
    assert [s.t_ns for s in sb] == [s.t_ns for s in sf]
    np.testing.assert_allclose(np.stack([s.T_w_b for s in sb]), np.stack([s.T_w_b for s in sf]), atol=1e-7)
    np.testing.assert_allclose(eb, ef, atol=1e-7)
    if not extrinsics:  # (2 s do not separate T_b_c from the trajectory: both move together)
        assert np.sqrt(np.mean(position_errors(sf, rec.pose_at) ** 2)) < 2e-3  # near the truth
