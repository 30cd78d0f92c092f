"""gtsam adapter: round trips, and gtsam's conventions measured against tagvio.geometry.lie."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from tagvio.errors import GeometryError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.gtsam_adapter import (
    cal3_s2_from_camera,
    cal3ds2_from_camera,
    cal3fisheye_from_camera,
    calibration_from_camera,
    calibration_param_index,
    camera_from_calibration,
    has_calibration,
    matrices_from_poses3,
    matrix_from_pose3,
    matrix_from_rot3,
    pose3_from_matrix,
    poses3_from_matrices,
    rot3_from_matrix,
)
from tagvio.geometry.lie import (
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    se3_adjoint,
    se3_apply,
    se3_exp,
    se3_inv,
    se3_log,
    so3_exp,
    so3_log,
)
from tagvio.geometry.projection import project_points

EUROC = PinholeCamera(
    752,
    480,
    458.654,
    457.296,
    367.215,
    248.375,
    "radtan",
    (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
)
FISHEYE = PinholeCamera(
    640, 480, 280.0, 281.0, 319.5, 240.5, "equidistant", (0.00348, 0.000715, -0.00205, 0.000203)
)


def _random_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xi = np.concatenate([rng.normal(0.0, 1.0, (n, 3)), rng.normal(0.0, 3.0, (n, 3))], axis=1)
    return se3_exp(xi)


def test_pose3_and_rot3_round_trips() -> None:
    T = _random_poses(50, 0)
    for Ti in T:
        p = pose3_from_matrix(Ti)
        np.testing.assert_allclose(matrix_from_pose3(p), Ti, rtol=0, atol=1e-15)
        np.testing.assert_allclose(p.translation(), Ti[:3, 3], rtol=0, atol=1e-15)
        r = rot3_from_matrix(Ti[:3, :3])
        np.testing.assert_allclose(matrix_from_rot3(r), Ti[:3, :3], rtol=0, atol=1e-15)
    poses = poses3_from_matrices(T)
    assert len(poses) == 50
    np.testing.assert_allclose(matrices_from_poses3(poses), T, rtol=0, atol=1e-15)
    assert matrices_from_poses3([]).shape == (0, 4, 4)


def test_pose3_retract_is_the_exponential_map_on_the_right() -> None:
    """gtsam 4.3 wheel: Pose3.retract(xi) == T Exp(xi) with xi = [omega, v] (Expmap, not Cayley)."""
    T = _random_poses(100, 1)
    rng = np.random.default_rng(2)
    xi = rng.normal(0.0, 1.0, (100, 6))
    xi[:, :3] *= 2.5 / np.maximum(1.0, np.linalg.norm(xi[:, :3], axis=1, keepdims=True))  # large rotations
    for Ti, x in zip(T, xi):
        P = pose3_from_matrix(Ti)
        np.testing.assert_allclose(matrix_from_pose3(P.retract(x)), Ti @ se3_exp(x), rtol=0, atol=1e-12)
        np.testing.assert_allclose(gtsam.Pose3.Expmap(x).matrix(), se3_exp(x), rtol=0, atol=1e-12)
        np.testing.assert_allclose(gtsam.Pose3.Logmap(P), se3_log(Ti), rtol=0, atol=1e-10)
        Q = Ti @ se3_exp(x)
        np.testing.assert_allclose(P.localCoordinates(pose3_from_matrix(Q)), x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P.AdjointMap(), se3_adjoint(Ti), rtol=0, atol=1e-12)
        R = rot3_from_matrix(Ti[:3, :3])
        np.testing.assert_allclose(
            matrix_from_rot3(R.retract(x[:3])), Ti[:3, :3] @ so3_exp(x[:3]), rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(gtsam.Rot3.Logmap(R), so3_log(Ti[:3, :3]), rtol=0, atol=1e-10)
    # a Cayley retraction would differ from Exp by O(|omega|^3): at |omega| = 1 by far more than 1e-12
    x = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    cayley_R = np.linalg.solve(
        np.eye(3) - 0.5 * gtsam.Rot3.Hat(x[:3]), np.eye(3) + 0.5 * gtsam.Rot3.Hat(x[:3])
    )
    assert np.abs(cayley_R - so3_exp(x[:3])).max() > 1e-2


def test_pose3_compose_inverse_and_transform_agree_with_lie() -> None:
    T = _random_poses(2, 3)
    A, B = pose3_from_matrix(T[0]), pose3_from_matrix(T[1])
    np.testing.assert_allclose(matrix_from_pose3(A.compose(B)), T[0] @ T[1], atol=1e-12)
    np.testing.assert_allclose(matrix_from_pose3(A.inverse()), se3_inv(T[0]), atol=1e-12)
    np.testing.assert_allclose(matrix_from_pose3(A.between(B)), se3_inv(T[0]) @ T[1], atol=1e-12)
    p = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(A.transformFrom(p), se3_apply(T[0], p), atol=1e-12)


def test_rot3_quaternion_order_is_w_first() -> None:
    R = so3_exp([0.1, -0.4, 0.7])
    w, x, y, z = matrix_to_quat_wxyz(R)
    np.testing.assert_allclose(gtsam.Rot3.Quaternion(w, x, y, z).matrix(), R, atol=1e-15)
    q = rot3_from_matrix(R).toQuaternion()
    np.testing.assert_allclose(q.coeffs(), [x, y, z, w], atol=1e-15)  # Eigen's coeffs(): x, y, z, w
    np.testing.assert_allclose(quat_wxyz_to_matrix([q.w(), q.x(), q.y(), q.z()]), R, atol=1e-15)


def test_calibrations_agree_with_the_camera_model() -> None:
    rng = np.random.default_rng(4)
    xn = rng.uniform(-0.6, 0.6, (30, 2))
    for cam, cls in [(EUROC, gtsam.Cal3DS2), (FISHEYE, gtsam.Cal3Fisheye)]:
        cal = calibration_from_camera(cam)
        assert isinstance(cal, cls)
        ours = cam.distort(xn)
        theirs = np.array([cal.uncalibrate(x) for x in xn])
        np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-9)
    plain = PinholeCamera(640, 480, 400.0, 410.0, 320.0, 240.0)
    cal = calibration_from_camera(plain)
    assert isinstance(cal, gtsam.Cal3_S2)
    np.testing.assert_allclose(cal.K(), plain.K, atol=0)
    np.testing.assert_allclose(cal3ds2_from_camera(plain).K(), plain.K, atol=0)
    np.testing.assert_allclose(cal3ds2_from_camera(EUROC).k(), EUROC.dist_coeffs, atol=0)


def test_gtsam_camera_pose_is_T_w_c() -> None:
    """gtsam.PinholeCameraCal3DS2(pose=T_w_c).project(p_w) == cam.project(T_c_w p_w)."""
    T_w_c = _random_poses(1, 5)[0]
    p_c = np.array([[0.3, -0.2, 3.0], [-0.5, 0.4, 2.0]])
    p_w = se3_apply(T_w_c, p_c)
    gcam = gtsam.PinholeCameraCal3DS2(pose3_from_matrix(T_w_c), cal3ds2_from_camera(EUROC))
    uv, _ = EUROC.project(p_c)
    np.testing.assert_allclose(np.array([gcam.project(p) for p in p_w]), uv, rtol=0, atol=1e-9)


def test_adapter_errors() -> None:
    with pytest.raises(GeometryError, match=r"pose3_from_matrix: expected shape \(4, 4\), got \(3, 4\)"):
        pose3_from_matrix(np.zeros((3, 4)))
    with pytest.raises(GeometryError, match="rot3_from_matrix: not a rotation matrix"):
        rot3_from_matrix(np.diag([1.0, 1.0, 1.1]))
    with pytest.raises(GeometryError, match="not a rotation matrix"):
        rot3_from_matrix(np.diag([1.0, 1.0, -1.0]))  # a reflection
    T = np.eye(4)
    T[3, 0] = 1.0
    with pytest.raises(GeometryError, match=r"last row must be \[0, 0, 0, 1\]"):
        pose3_from_matrix(T)
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(GeometryError, match="NaN or infinite"):
        pose3_from_matrix(T)
    with pytest.raises(GeometryError, match=r"expected shape \(N, 4, 4\)"):
        poses3_from_matrices(np.eye(4))
    with pytest.raises(GeometryError, match="Cal3DS2 is the radtan model; this camera is equidistant"):
        cal3ds2_from_camera(FISHEYE)
    k3cam = PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0, "radtan", (-0.2, 0.05, 0.0, 0.0, 0.01))
    with pytest.raises(GeometryError, match="Cal3DS2 has no k3 term"):
        cal3ds2_from_camera(k3cam)
    with pytest.raises(GeometryError, match="Cal3Fisheye is the equidistant model"):
        cal3fisheye_from_camera(EUROC)
    with pytest.raises(GeometryError, match="Cal3_S2 has no distortion"):
        cal3_s2_from_camera(EUROC)


_GTSAM_CAMERAS = {
    "none": PinholeCamera(640, 480, 400.0, 410.0, 320.5, 239.5),
    "radtan": EUROC,
    "equidistant": FISHEYE,
}
_GTSAM_CLASSES = {
    "none": "PinholeCameraCal3_S2",
    "radtan": "PinholeCameraCal3DS2",
    "equidistant": "PinholeCameraCal3Fisheye",
}


@pytest.mark.parametrize("model", sorted(_GTSAM_CAMERAS))
def test_numpy_camera_and_gtsam_calibration_agree(model: str) -> None:
    """On random points over the whole field of view: the same pixels to 1e-9 px, the same point
    Jacobian, and the intrinsics Jacobian is gtsam's ``Dcal`` without the skew column; through a
    posed camera (``project_points``) the same pose and world point Jacobians."""
    cam = _GTSAM_CAMERAS[model]
    cal = calibration_from_camera(cam)
    gcam = getattr(gtsam, _GTSAM_CLASSES[model])(gtsam.Pose3(), cal)
    rng = np.random.default_rng(7)
    px = np.c_[rng.uniform(-0.5, cam.width - 0.5, 300), rng.uniform(-0.5, cam.height - 0.5, 300)]
    rays = cam.unproject(px)
    p = rays * rng.uniform(0.3, 20.0, (300, 1))
    uv, Jp, Jk, valid = cam.project_with_jacobians(p)
    assert valid.all()
    # and through a posed camera: the pose and world point Jacobians of project_points
    T_w_c = _random_poses(1, 8)[0]
    gposed = getattr(gtsam, _GTSAM_CLASSES[model])(pose3_from_matrix(T_w_c), cal)
    p_w = p @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    pr = project_points(cam, T_w_c, p_w)
    cols = list(calibration_param_index(cam))
    for i in range(p.shape[0]):
        Dpose, Dpoint = np.zeros((2, 6), order="F"), np.zeros((2, 3), order="F")
        Dcal = np.zeros((2, cal.dim()), order="F")
        g = gcam.project(p[i], Dpose, Dpoint, Dcal)
        np.testing.assert_allclose(uv[i], g, rtol=0, atol=1e-9)
        np.testing.assert_allclose(Jp[i], Dpoint, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(Jk[i], Dcal[:, cols], rtol=1e-9, atol=1e-9)
        g = gposed.project(p_w[i], Dpose, Dpoint, Dcal)
        np.testing.assert_allclose(pr.uv[i], g, rtol=0, atol=1e-8)
        np.testing.assert_allclose(pr.J_pose[i], Dpose, rtol=1e-8, atol=1e-8 * np.abs(Dpose).max())
        np.testing.assert_allclose(pr.J_point[i], Dpoint, rtol=1e-8, atol=1e-8 * np.abs(Dpoint).max())
        np.testing.assert_allclose(pr.J_params[i], Dcal[:, cols], rtol=1e-8, atol=1e-8)
    assert camera_from_calibration(cal, cam.width, cam.height) == cam


def test_k3_has_no_gtsam_calibration_and_other_kinds_are_refused() -> None:
    k3 = PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0, "radtan", (-0.2, 0.05, 0.0, 0.0, 0.01))
    assert not has_calibration(k3)
    assert has_calibration(EUROC) and has_calibration(FISHEYE)
    assert has_calibration(dataclasses.replace(k3, dist_coeffs=(-0.2, 0.05, 0.0, 0.0, 0.0)))
    with pytest.raises(GeometryError, match="camera_from_calibration: Cal3Bundler is not one of"):
        camera_from_calibration(gtsam.Cal3Bundler(), 640, 480)
    with pytest.raises(GeometryError, match=r"camera_from_calibration: skew 0\.5 is not supported"):
        camera_from_calibration(gtsam.Cal3_S2(400.0, 400.0, 0.5, 320.0, 240.0), 640, 480)
