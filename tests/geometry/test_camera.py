"""PinholeCamera: agreement with OpenCV, round trips, analytic Jacobians, validity and errors."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tagvio.errors import GeometryError
from tagvio.geometry.camera import PinholeCamera, distortion_from_name

# EuRoC cam0 (V1_01): intrinsics, radtan coefficients, resolution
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
RADTAN5 = PinholeCamera(640, 480, 500.0, 502.0, 321.0, 239.0, "radtan", (-0.2, 0.05, 0.001, -0.0005, -0.01))
# a wide-angle lens with Kalibr 'equi' coefficients of the TUM-VI kind; its image corners are 82 deg
# off the optical axis (a TUM-VI camera itself sees beyond 90 deg: see test_fisheye_beyond_90_degrees)
FISHEYE = PinholeCamera(
    640, 480, 280.0, 281.0, 319.5, 240.5, "equidistant", (0.00348, 0.000715, -0.00205, 0.000203)
)
TUMVI = PinholeCamera(
    512, 512, 190.97, 190.97, 254.93, 256.89, "equidistant", (0.00348, 0.000715, -0.00205, 0.000203)
)
PLAIN = PinholeCamera(640, 480, 400.0, 410.0, 320.0, 240.0)
CAMERAS = {"euroc": EUROC, "radtan5": RADTAN5, "fisheye": FISHEYE, "none": PLAIN}


def _points(rng: np.random.Generator, n: int, max_angle: float) -> np.ndarray:
    """Points in front of the camera within ``max_angle`` of the optical axis, depth 0.3..10 m."""
    ang = rng.uniform(0.0, max_angle, n)
    az = rng.uniform(-np.pi, np.pi, n)
    d = np.stack([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)], axis=-1)
    return d * rng.uniform(0.3, 10.0, (n, 1))


def _grid(cam: PinholeCamera, nu: int = 60, nv: int = 40) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(-0.5, cam.width - 0.5, nu), np.linspace(-0.5, cam.height - 0.5, nv))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


# ------------------------------------------------------------------------------- OpenCV agreement


@pytest.mark.parametrize("name", ["euroc", "radtan5", "none"])
def test_project_matches_cv2_project_points(name: str) -> None:
    cam = CAMERAS[name]
    p = _points(np.random.default_rng(1), 500, math.radians(50))
    uv, valid = cam.project(p)
    K, dist = cam.to_opencv()
    ref = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)[0][:, 0]
    assert valid.all()
    np.testing.assert_allclose(uv, ref, rtol=0, atol=1e-9)


def test_project_matches_cv2_fisheye_project_points() -> None:
    p = _points(np.random.default_rng(2), 500, math.radians(85))
    uv, valid = FISHEYE.project(p)
    K, dist = FISHEYE.to_opencv()
    ref = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)[0][:, 0]
    assert valid.all()
    np.testing.assert_allclose(uv, ref, rtol=0, atol=1e-9)


def test_undistort_matches_cv2_over_whole_euroc_image() -> None:
    uv = _grid(EUROC)
    xn = EUROC.undistort(uv)
    K, dist = EUROC.to_opencv()
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, criteria=crit)[:, 0]
    np.testing.assert_allclose(xn, ref, rtol=0, atol=1e-9)
    # OpenCV's default (5 fixed iterations) is visibly off in the corners; ours is exact
    assert np.abs(EUROC.distort(xn) - uv).max() < 1e-6


def test_undistort_matches_cv2_fisheye() -> None:
    uv = _grid(FISHEYE)
    xn = FISHEYE.undistort(uv)
    K, dist = FISHEYE.to_opencv()
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), K, dist, criteria=crit)[:, 0]
    np.testing.assert_allclose(xn, ref, rtol=0, atol=1e-8)


# ---------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_project_unproject_round_trip_whole_image(name: str) -> None:
    cam = CAMERAS[name]
    uv = _grid(cam)
    rays = cam.unproject(uv)
    assert np.all(np.isfinite(rays))
    np.testing.assert_array_equal(rays[:, 2], 1.0)
    back, valid = cam.project(rays * 3.7)
    assert valid.all()
    assert np.abs(back - uv).max() < 1e-6


def test_unproject_unit_rays() -> None:
    rays = EUROC.unproject(_grid(EUROC, 5, 5), unit=True)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-15)
    assert np.all(rays[:, 2] > 0)


def test_principal_point_and_pinhole_formula() -> None:
    uv, _ = EUROC.project(np.array([[0.0, 0.0, 2.0]]))
    np.testing.assert_allclose(uv, [[EUROC.cx, EUROC.cy]], atol=1e-12)
    uv, _ = PLAIN.project(np.array([[0.2, -0.1, 2.0]]))
    np.testing.assert_allclose(uv, [[320.0 + 400.0 * 0.1, 240.0 - 410.0 * 0.05]], atol=1e-12)
    np.testing.assert_allclose(PLAIN.undistort(uv), [[0.1, -0.05]], atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["euroc", "radtan5", "fisheye"]),
    u=st.floats(0.0, 1.0),
    v=st.floats(0.0, 1.0),
    depth=st.floats(0.05, 100.0),
)
def test_property_unproject_then_project(name: str, u: float, v: float, depth: float) -> None:
    cam = CAMERAS[name]
    uv = np.array([[u * cam.width - 0.5, v * cam.height - 0.5]])
    ray = cam.unproject(uv)
    back, valid = cam.project(ray * depth)
    assert valid[0]
    assert np.abs(back - uv).max() < 1e-6


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["euroc", "radtan5", "fisheye", "none"]),
    x=st.floats(-0.6, 0.6),
    y=st.floats(-0.45, 0.45),
    z=st.floats(0.01, 50.0),
)
def test_property_project_then_unproject(name: str, x: float, y: float, z: float) -> None:
    cam = CAMERAS[name]
    p = np.array([[x * z, y * z, z]])
    uv, valid = cam.project(p)
    assert valid[0]
    ray = cam.unproject(uv)
    np.testing.assert_allclose(ray[0], [x, y, 1.0], rtol=0, atol=1e-9)


# ------------------------------------------------------------------------------------ Jacobians


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_jacobian_matches_central_differences(name: str) -> None:
    cam = CAMERAS[name]
    p = _points(np.random.default_rng(3), 40, math.radians(45))
    p[0] = [0.0, 0.0, 1.5]  # on the optical axis (equidistant series branch)
    p[1] = [1e-9, -2e-9, 1.0]
    uv, J, valid = cam.project_with_jacobian(p)
    assert valid.all()
    np.testing.assert_array_equal(uv, cam.project(p)[0])
    h = 1e-6
    num = np.zeros_like(J)
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        num[:, :, k] = (cam.project(p + d)[0] - cam.project(p - d)[0]) / (2 * h)
    scale = np.abs(num).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(J, num, rtol=0, atol=1e-6 * scale.max())
    assert np.abs(J - num).max() / scale.max() < 1e-7


def test_jacobian_of_pinhole_is_exact() -> None:
    p = np.array([[0.3, -0.2, 2.0]])
    _, J, _ = PLAIN.project_with_jacobian(p)
    x, y, z = p[0]
    expected = np.array([[400.0 / z, 0.0, -400.0 * x / z**2], [0.0, 410.0 / z, -410.0 * y / z**2]])
    np.testing.assert_allclose(J[0], expected, atol=1e-12)


# ----------------------------------------------------------------------------- validity, bounds


def test_points_behind_or_on_the_image_plane_are_invalid_and_nan() -> None:
    p = np.array([[0.1, 0.1, 1.0], [0.1, 0.1, 0.0], [0.1, 0.1, -1.0], [0.0, 0.0, 1e-7]])
    uv, J, valid = EUROC.project_with_jacobian(p)
    np.testing.assert_array_equal(valid, [True, False, False, False])
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1:]))
    assert np.all(np.isnan(J[1:]))


def test_beyond_monotonic_range_is_invalid_and_has_no_preimage() -> None:
    # r_d(r) = r (1 - 0.5 r^2) peaks at r^2 = 2/3 (r_d = 0.544)
    cam = PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0, "radtan", (-0.5, 0.0, 0.0, 0.0))
    assert cam.max_radius2 == pytest.approx(2.0 / 3.0, rel=1e-12)
    _, valid = cam.project(np.array([[0.5, 0.0, 1.0], [0.9, 0.0, 1.0]]))
    np.testing.assert_array_equal(valid, [True, False])
    uv = np.array([[320.0 + 400.0 * 0.5, 240.0], [320.0 + 400.0 * 0.6, 240.0]])
    xn = cam.undistort(uv)
    assert np.all(np.isnan(xn[1]))
    assert xn[0, 0] ** 2 < 2.0 / 3.0  # the preimage on the monotonic branch
    np.testing.assert_allclose(cam.distort(xn[:1]), uv[:1], atol=1e-9)


def test_equidistant_monotonic_limit() -> None:
    fish = PinholeCamera(640, 480, 300.0, 300.0, 320.0, 240.0, "equidistant", (-0.3, 0.0, 0.0, 0.0))
    th_max = 1.0 / math.sqrt(0.9)  # d/dt [t - 0.3 t^3] = 1 - 0.9 t^2
    assert fish.max_theta == pytest.approx(th_max, rel=1e-12)
    assert fish.max_radius2 == pytest.approx(math.tan(th_max) ** 2, rel=1e-12)
    p = np.array([[math.tan(th_max - 0.01), 0.0, 1.0], [math.tan(th_max + 0.01), 0.0, 1.0]])
    _, valid = fish.project(p)
    np.testing.assert_array_equal(valid, [True, False])
    th_d_max = th_max - 0.3 * th_max**3
    uv = np.array([[320.0 + 300.0 * (th_d_max - 1e-3), 240.0], [320.0 + 300.0 * (th_d_max + 1e-3), 240.0]])
    xn = fish.undistort(uv)
    assert np.all(np.isnan(xn[1])) and np.arctan(xn[0, 0]) < th_max
    np.testing.assert_allclose(fish.distort(xn[:1]), uv[:1], atol=1e-9)
    assert FISHEYE.max_theta == pytest.approx(math.pi / 2)


def test_fisheye_beyond_90_degrees_has_no_z1_ray() -> None:
    corner = np.array([[-0.5, -0.5], [255.0, 257.0]])
    rays = TUMVI.unproject(corner)
    assert np.all(np.isnan(rays[0])) and np.all(np.isfinite(rays[1]))


def test_in_image_uses_pixel_centre_convention() -> None:
    uv = np.array([[-0.5, -0.5], [751.5, 479.5], [-0.51, 10.0], [10.0, 479.51], [np.nan, 1.0], [5.0, 5.0]])
    np.testing.assert_array_equal(EUROC.in_image(uv), [True, True, False, False, False, True])
    np.testing.assert_array_equal(EUROC.in_image(uv, margin=5.5), [False, False, False, False, False, True])
    with pytest.raises(GeometryError, match=r"shape \(N, 2\)"):
        EUROC.in_image(np.zeros(2))


# -------------------------------------------------------------------------- OpenCV conversions


def test_to_and_from_opencv() -> None:
    for cam in CAMERAS.values():
        K, dist = cam.to_opencv()
        back = PinholeCamera.from_opencv(
            K, dist, cam.width, cam.height, fisheye=cam.distortion == "equidistant"
        )
        assert back == cam
    K, dist = PLAIN.to_opencv()
    np.testing.assert_array_equal(dist, np.zeros(4))
    np.testing.assert_array_equal(K, [[400.0, 0.0, 320.0], [0.0, 410.0, 240.0], [0.0, 0.0, 1.0]])
    with pytest.raises(GeometryError, match="K must be 3x3"):
        PinholeCamera.from_opencv(np.eye(2), [], 10, 10)
    with pytest.raises(GeometryError, match="K must be"):
        PinholeCamera.from_opencv([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [], 10, 10)


def test_distortion_names() -> None:
    assert distortion_from_name("radial-tangential") == "radtan"
    assert distortion_from_name("plumb_bob") == "radtan"
    assert distortion_from_name("EQUI") == "equidistant"
    assert distortion_from_name("fisheye") == "equidistant"
    assert distortion_from_name("none") == "none"
    with pytest.raises(GeometryError, match="unknown distortion model 'kannala'"):
        distortion_from_name("kannala")


# ---------------------------------------------------------------------------------- bad input


def test_constructor_validation() -> None:
    with pytest.raises(GeometryError, match="focal lengths must be positive"):
        PinholeCamera(10, 10, -1.0, 1.0, 5.0, 5.0)
    with pytest.raises(GeometryError, match="width must be a positive integer"):
        PinholeCamera(0, 10, 1.0, 1.0, 5.0, 5.0)
    with pytest.raises(GeometryError, match="height must be a positive integer"):
        PinholeCamera(10, 10.5, 1.0, 1.0, 5.0, 5.0)  # type: ignore[arg-type]
    with pytest.raises(GeometryError, match="cx must be finite"):
        PinholeCamera(10, 10, 1.0, 1.0, math.nan, 5.0)
    with pytest.raises(GeometryError, match="unknown distortion model 'equi'"):
        PinholeCamera(10, 10, 1.0, 1.0, 5.0, 5.0, "equi", (0.0,) * 4)  # type: ignore[arg-type]
    with pytest.raises(GeometryError, match="'radtan' takes 4 or 5 coefficients, got 3"):
        PinholeCamera(10, 10, 1.0, 1.0, 5.0, 5.0, "radtan", (0.0, 0.0, 0.0))
    with pytest.raises(GeometryError, match="'equidistant' takes 4 coefficients, got 5"):
        PinholeCamera(10, 10, 1.0, 1.0, 5.0, 5.0, "equidistant", (0.0,) * 5)
    with pytest.raises(GeometryError, match="'none' takes 0 coefficients, got 4"):
        PinholeCamera(10, 10, 1.0, 1.0, 5.0, 5.0, "none", (0.0,) * 4)
    with pytest.raises(GeometryError, match="dist_coeffs must be finite"):
        PinholeCamera(10, 10, 1.0, 1.0, 5.0, 5.0, "radtan", (0.0, math.inf, 0.0, 0.0))


def test_constructor_normalizes_types_and_is_frozen() -> None:
    cam = PinholeCamera(np.int64(752), 480, 458, 457.0, 367.0, 248.0, "radtan", [0.1, 0.0, 0.0, 0.0])  # type: ignore[arg-type]
    assert type(cam.width) is int and type(cam.fx) is float
    assert cam.dist_coeffs == (0.1, 0.0, 0.0, 0.0)
    assert hash(cam) == hash(
        PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (0.1, 0.0, 0.0, 0.0))
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        cam.fx = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("method", "arg", "match"),
    [
        ("project", np.zeros(3), r"project: expected an array of shape \(N, 3\), got \(3,\)"),
        ("project", np.zeros((4, 2)), r"shape \(N, 3\), got \(4, 2\)"),
        ("project_with_jacobian", np.array([[0.0, np.nan, 1.0]]), "row 0 has NaN or infinite values"),
        ("project", np.array([[0.0, 0.0, 1.0], [np.inf, 0.0, 1.0]]), "row 1 has NaN or infinite"),
        ("undistort", np.zeros((3, 3)), r"undistort: expected an array of shape \(N, 2\)"),
        ("unproject", np.array([[np.nan, 1.0]]), "row 0 has NaN"),
        ("distort", np.zeros((2, 2, 2)), r"distort: expected an array of shape \(N, 2\)"),
    ],
)
def test_bad_input_raises(method: str, arg: np.ndarray, match: str) -> None:
    with pytest.raises(GeometryError, match=match):
        getattr(EUROC, method)(arg)


def test_empty_input() -> None:
    uv, J, valid = FISHEYE.project_with_jacobian(np.zeros((0, 3)))
    assert uv.shape == (0, 2) and J.shape == (0, 2, 3) and valid.shape == (0,)
    assert EUROC.unproject(np.zeros((0, 2))).shape == (0, 3)


@settings(max_examples=60, deadline=None)
@given(
    k=st.tuples(st.floats(-0.45, 0.2), st.floats(-0.1, 0.25), st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3)),
    k3=st.floats(-0.05, 0.05),
    fisheye=st.booleans(),
    radius=st.floats(0.0, 0.95),
    angle=st.floats(-np.pi, np.pi),
)
def test_property_undistort_inverts_distort_for_random_models(
    k: tuple[float, float, float, float], k3: float, fisheye: bool, radius: float, angle: float
) -> None:
    """Within the monotonic range (and at most 1.2 normalized radius) undistort(distort(x)) == x."""
    if fisheye:
        cam = PinholeCamera(
            640, 480, 300.0, 300.0, 320.0, 240.0, "equidistant", (k[0] * 0.1, k[1] * 0.1, k[2], k3 * 0.1)
        )
    else:
        cam = PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0, "radtan", (*k, k3))
    r = radius * min(1.2, math.sqrt(cam.max_radius2))
    xn = np.array([[r * math.cos(angle), r * math.sin(angle)]])
    back = cam.undistort(cam.distort(xn))
    np.testing.assert_allclose(back, xn, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_intrinsics_jacobian_matches_central_differences(name: str) -> None:
    """``project_with_jacobians``: the point Jacobian is ``project_with_jacobian``'s and the
    intrinsics Jacobian matches central differences over :meth:`with_params`."""
    cam = CAMERAS[name]
    rng = np.random.default_rng(4)
    p = np.c_[rng.uniform(-0.5, 0.5, (60, 2)), np.ones(60)] * rng.uniform(0.5, 6.0, (60, 1))
    uv, Jp, Jk, valid = cam.project_with_jacobians(p)
    uv1, Jp1, valid1 = cam.project_with_jacobian(p)
    np.testing.assert_array_equal(uv, uv1)
    np.testing.assert_array_equal(Jp, Jp1)
    np.testing.assert_array_equal(valid, valid1)
    params = cam.as_params()
    assert Jk.shape == (60, 2, params.size) and len(cam.param_names) == params.size
    for i, pname in enumerate(cam.param_names):
        h = 1e-6 * max(1.0, abs(params[i]))
        hi, lo = params.copy(), params.copy()
        hi[i] += h
        lo[i] -= h
        d = (cam.with_params(hi).project(p)[0] - cam.with_params(lo).project(p)[0]) / (2 * h)
        tol = 2e-5 * max(1.0, float(np.abs(d).max()))
        np.testing.assert_allclose(Jk[:, :, i], d, atol=tol, err_msg=pname)


def test_params_round_trip_and_names() -> None:
    assert RADTAN5.param_names == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    assert EUROC.param_names == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
    assert FISHEYE.param_names == ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")
    assert PLAIN.param_names == ("fx", "fy", "cx", "cy")
    for cam in CAMERAS.values():
        np.testing.assert_array_equal(cam.as_params(), (cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist_coeffs))
        assert PinholeCamera.from_params(cam.as_params(), cam.width, cam.height, cam.distortion) == cam
        assert cam.with_params(cam.as_params()) == cam
    with pytest.raises(GeometryError, match="distortion 'radtan' takes 4 or 5 coefficients, got 3"):
        EUROC.with_params([400.0, 400.0, 320.0, 240.0, 0.1, 0.2, 0.3])
    with pytest.raises(GeometryError, match=r"from_params: expected fx, fy, cx, cy and coefficients"):
        PinholeCamera.from_params([400.0, 400.0], 640, 480)
