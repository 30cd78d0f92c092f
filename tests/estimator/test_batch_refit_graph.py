"""The second stage's graph (tagvio.estimator.batch_refit.refit_graph) on hand-made corner
factors: which detections are left out, which stay, and that plain least squares is plain."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, T, X

from tagvio.estimator.batch_refit import detection_errors_px, refit_graph
from tagvio.estimator.tag_factor import TagCornerFactorData, make_tag_corner_factor
from tagvio.estimator.window import FactorRecord
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

CAM = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5))
SIZE = 0.16


def _tag(k: int) -> np.ndarray:
    Tt = se3_exp(np.r_[np.pi, 0.0, 0.0, 0.0, 0.0, 0.0])  # facing the camera at the origin
    Tt[:3, 3] = [0.3 * (k - 1), 0.0, 1.5]
    return Tt


def _data(pose: int, shifts: list[float], variable: tuple[bool, ...] | None = None,
          ext: bool = False) -> TagCornerFactorData:
    """One image of the camera at the origin (body = camera) seeing tags 0..len(shifts)-1, each
    detection's corners moved right by its shift (px)."""
    n = len(shifts)
    variable = variable or (False,) * n
    tags = [_tag(k) for k in range(n)]
    p_w = np.concatenate([tag_corners(SIZE) @ Tt[:3, :3].T + Tt[:3, 3] for Tt in tags])
    uv, valid = CAM.project(p_w)
    assert valid.all()
    uv = uv + np.repeat(np.array([[s, 0.0] for s in shifts]), 4, axis=0)
    return TagCornerFactorData(
        camera=CAM, uv=uv, P_t=np.concatenate([tag_corners(SIZE)] * n),
        tag_slot=np.repeat(np.arange(n), 4),
        tag_T_w_t=tuple(None if v else Tt for v, Tt in zip(variable, tags)),
        tag_keys=tuple(T(k) if v else None for k, v in enumerate(variable)),
        T_b_c=np.eye(4), extrinsic_key=C(0) if ext else None, pose_key=X(pose),
    )


def _records(datas: list[TagCornerFactorData]) -> list[FactorRecord]:
    return [FactorRecord(make_tag_corner_factor(d, 1.0, 2.0), frozenset(), "tags", d) for d in datas]


def _values(n_poses: int, n_tags: int = 3, ext: bool = False) -> gtsam.Values:
    v = gtsam.Values()
    for i in range(n_poses):
        v.insert(X(i), gtsam.Pose3())
    for k in range(n_tags):
        v.insert(T(k), gtsam.Pose3(_tag(k)))
    if ext:
        v.insert(C(0), gtsam.Pose3())
    return v


def test_the_detection_beyond_the_threshold_is_left_out_the_others_rebuilt() -> None:
    datas = [_data(0, [0.0, 30.0, 0.5]), _data(1, [0.0, 0.0, 0.0])]
    v = _values(2)
    np.testing.assert_allclose(detection_errors_px(datas[0], v), [0.0, 30.0, 0.5], atol=1e-9)
    g = refit_graph(_records(datas), v, 1.0, None, 10.0)
    assert g.kept_sole_view == 0 and len(g.rejected) == 1
    key, uv = g.rejected[0]
    assert key == X(0)
    np.testing.assert_array_equal(uv, datas[0].uv[4:8])
    assert g.graph.size() == 2 and [d.n_corners for d in g.tag_data] == [8, 12]
    # the rebuilt factor of image 0: tags 0 and 2 only, plain least squares (cost = sum e^2 / 2)
    np.testing.assert_allclose(detection_errors_px(g.tag_data[0], v), [0.0, 0.5], atol=1e-9)
    assert abs(g.graph.at(0).error(v) - 0.5 * 4 * 0.5**2) < 1e-9
    # no threshold: nothing left out
    assert refit_graph(_records(datas), v, 1.0, None, None).rejected == []


def test_least_squares_and_huber_costs_of_the_rebuilt_factors() -> None:
    d = _data(0, [3.0])  # 4 corners 3 sigma off
    v = _values(1)
    plain = refit_graph(_records([d]), v, 1.0, None, None).graph.error(v)
    huber = refit_graph(_records([d]), v, 1.0, 2.0, None).graph.error(v)
    assert abs(plain - 4 * 0.5 * 3.0**2) < 1e-9  # 18
    assert abs(huber - 4 * (2.0 * 3.0 - 0.5 * 2.0**2)) < 1e-9  # Huber rho(3) at k = 2: 4 each


def test_an_outlier_that_is_the_only_view_of_an_estimated_tag_stays() -> None:
    # tag 1 estimated: seen in image 0 (30 px off) only; tag 2 estimated: also seen well in image 1
    datas = [_data(0, [0.0, 30.0, 30.0], variable=(False, True, True)),
             _data(1, [0.0, 0.0, 0.0], variable=(False, False, True))]
    g = refit_graph(_records(datas), _values(2), 1.0, None, 10.0)
    assert g.kept_sole_view == 1 and len(g.rejected) == 1
    assert [d.n_corners for d in g.tag_data] == [8, 12]
    assert g.tag_data[0].tag_keys == (None, T(1))


def test_an_outlier_that_is_the_only_view_through_estimated_extrinsics_stays() -> None:
    datas = [_data(0, [30.0], ext=True), _data(1, [0.0])]
    g = refit_graph(_records(datas), _values(2, ext=True), 1.0, None, 10.0)
    assert g.kept_sole_view == 1 and g.rejected == []


def test_a_detection_behind_the_camera_is_kept() -> None:
    """No corner projects (a pose looking away): no residual at that solution, so nothing to
    judge it by; leaving it out would hand the state to the other factors alone."""
    d = _data(0, [0.0, 0.0, 0.0])
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(se3_exp(np.r_[0.0, np.pi, 0.0, 0.0, 0.0, 0.0])))
    np.testing.assert_array_equal(detection_errors_px(d, v), [0.0, 0.0, 0.0])
    g = refit_graph(_records([d]), v, 1.0, None, 10.0)
    assert g.rejected == [] and g.graph.size() == 1
