"""``generate``: a simulated recording in memory (IMU, ground truth, true tag detections; images on demand).

Random streams are derived from the seed only (``numpy`` ``SeedSequence([seed, stream, ...])``):
IMU errors, detection noise and per-frame image noise are independent, and each is the same for a
given seed whatever else is switched on or off.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ScenarioError
from tagvio.geometry.lie import matrix_to_quat_xyzw
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.records import GroundTruth, ImuData, TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import TagMap, tag_corners
from tagvio.sim.build import frame_times_ns, imu_times_ns, make_motion, seconds
from tagvio.sim.checks import check_scenario
from tagvio.sim.imu import clean_imu, corrupt_imu
from tagvio.sim.motion import Motion, MotionSample
from tagvio.sim.render import Renderer
from tagvio.sim.spec import CameraSpec, Scenario
from tagvio.sim.world import World, build_world

FloatArray = NDArray[np.float64]

__all__ = ["Recording", "generate"]

_STREAM_IMU, _STREAM_DETECTIONS, _STREAM_IMAGE = 0, 1, 2


@dataclass(frozen=True)
class Recording:
    """A simulated recording. Frames: world w (gravity-aligned, z up), body b = IMU, cameras c.

    Camera stamps (``frame_times_ns``, detection messages, images) are on the camera clock: with a
    camera's ``time_offset_s`` they show the scene at IMU time ``t + time_offset_s``
    (``t_imu = t_cam + offset``); the truth and the IMU are on the IMU clock.

    ``imu`` holds the measured samples (biases, noise, scale errors), ``imu_clean`` the exact angular
    velocity and specific force. ``ground_truth`` has a state at every IMU sample. ``T_w_m`` is the
    pose of the tag map frame (identity unless the scenario puts the map on a plane).
    """

    scenario: Scenario
    seed: int
    duration_s: float
    rig: SensorRig
    tag_map: TagMap
    T_w_m: FloatArray
    imu: ImuData
    imu_clean: ImuData
    ground_truth: GroundTruth
    tag_detections: dict[str, list[TagDetectionsMessage]]
    frame_times_ns: dict[str, NDArray[np.int64]]
    landmarks_w: FloatArray
    world: World
    motion: Motion
    _renderers: dict[str, Renderer] = field(default_factory=dict, repr=False, compare=False)

    def state_at(self, t_ns: int | NDArray[np.int64]) -> MotionSample:
        """Exact states (pose, velocity, acceleration, angular velocity) at any times."""
        return self.motion.evaluate(seconds(self.scenario, np.atleast_1d(np.asarray(t_ns, dtype=np.int64))))

    def pose_at(self, t_ns: int | NDArray[np.int64]) -> FloatArray:
        """T_w_b (4, 4) at one time, or (N, 4, 4) for an array of times."""
        T = self.state_at(t_ns).T_w_b()
        return T[0] if np.ndim(t_ns) == 0 else T

    def camera_spec(self, camera: str) -> CameraSpec:
        for c in self.scenario.cameras:
            if c.name == camera:
                return c
        raise KeyError(f"no camera {camera!r}; the recording has {[c.name for c in self.scenario.cameras]}")

    def renderer(self, camera: str) -> Renderer:
        """The (cached) renderer of one camera."""
        r = self._renderers.get(camera)
        if r is None:
            r = Renderer(self.world, self.camera_spec(camera).camera, self.scenario.render)
            self._renderers[camera] = r
        return r

    def render(self, camera: str, t_ns: int, noise: bool = True) -> NDArray[np.uint8]:
        """The image (H, W) uint8 of ``camera`` exposed around ``t_ns`` (deterministic per seed)."""
        spec = self.camera_spec(camera)
        rs = self.scenario.render
        n = max(1, rs.blur_samples)
        offs = np.zeros(1) if n == 1 else (np.arange(n) / (n - 1) - 0.5) * rs.exposure_time_s
        t_s = float(seconds(self.scenario, np.array([t_ns]))[0]) + spec.time_offset_s
        poses = self.motion.evaluate(t_s + offs).T_w_b() @ spec.T_b_c
        idx = [c.name for c in self.scenario.cameras].index(camera)
        rng = np.random.default_rng([self.seed, _STREAM_IMAGE, idx, int(t_ns)]) if noise else None
        return self.renderer(camera).image(poses, t_s, rng)


def _true_detections(
    world: World,
    spec: CameraSpec,
    T_w_c: FloatArray,
    t_ns: NDArray[np.int64],
    scenario: Scenario,
    rng: np.random.Generator,
) -> list[TagDetectionsMessage]:
    """Tag corners from the true projection, with pixel noise, for tags that the camera sees whole:
    in front, facing it within ``max_angle_deg``, inside the image, large enough, not occluded."""
    det = scenario.detections
    cam = spec.camera
    tags = world.tag_map.tags
    nf = T_w_c.shape[0]
    if not tags:
        return [TagDetectionsMessage(int(t), spec.name, ()) for t in t_ns]
    T_w_t = np.stack([world.T_w_m @ t.T_m_t for t in tags])  # (K, 4, 4)
    corners_w = np.stack(
        [tag_corners(t.size) @ T[:3, :3].T + T[:3, 3] for t, T in zip(tags, T_w_t)]
    )  # (K,4,3)
    R_c_w = np.transpose(T_w_c[:, :3, :3], (0, 2, 1))  # (F, 3, 3)
    p_w_c = T_w_c[:, :3, 3]
    rel = corners_w[None] - p_w_c[:, None, None, :]  # (F, K, 4, 3)
    p_c = (rel.reshape(nf, -1, 3) @ np.transpose(R_c_w, (0, 2, 1))).reshape(rel.shape)
    uv, valid = cam.project(p_c.reshape(-1, 3))
    uv = uv.reshape(nf, len(tags), 4, 2)
    ok = valid.reshape(nf, len(tags), 4).all(axis=2) & (p_c[..., 2] > 0.05).all(axis=2)
    ok &= cam.in_image(uv.reshape(-1, 2), margin=det.margin_px).reshape(nf, len(tags), 4).all(axis=2)
    # Facing: angle between the tag normal and the line of sight from the tag centre to the camera.
    to_cam = p_w_c[:, None, :] - T_w_t[None, :, :3, 3]  # (F, K, 3)
    cosang = np.einsum("fkj,kj->fk", to_cam, T_w_t[:, :3, 2]) / np.linalg.norm(to_cam, axis=2)
    ok &= cosang > np.cos(np.deg2rad(det.max_angle_deg))
    edges = np.linalg.norm(uv - np.roll(uv, -1, axis=2), axis=3).min(axis=2)
    ok &= edges >= det.min_size_px
    # Occlusion: nothing (a box) may lie on the rays to the four corners and the centre. The room
    # is convex and tags lie on surfaces, so only box faces can hide a tag.
    fi, ki = np.nonzero(ok)
    occluders = world.occluders()
    if fi.size and occluders:
        # Pre-cull with bounding spheres: the segment camera -> tag centre must pass within the
        # tag's and an occluder's radii of that occluder's centre.
        pts = np.stack([world.planes[i].corners_w() for i in occluders])  # (P, 4, 3)
        centres = pts.mean(axis=1)
        radii = np.linalg.norm(pts - centres[:, None], axis=2).max(axis=1)
        o, d = p_w_c[fi], T_w_t[ki, :3, 3] - p_w_c[fi]
        tag_r = np.linalg.norm(corners_w[ki, 0] - T_w_t[ki, :3, 3], axis=1)
        risky = np.zeros(fi.size, dtype=bool)
        for c, r in zip(centres, radii):
            u = np.clip(np.einsum("nj,nj->n", c - o, d) / np.einsum("nj,nj->n", d, d), 0.0, 1.0)
            risky |= np.linalg.norm(o + u[:, None] * d - c, axis=1) < r + tag_r
        fi, ki = fi[risky], ki[risky]
    if fi.size and occluders:
        targets = np.concatenate(
            [0.98 * corners_w[ki] + 0.02 * T_w_t[ki, None, :3, 3], T_w_t[ki, None, :3, 3]], axis=1
        )  # (n, 5, 3), corners nudged inwards
        origins = np.repeat(p_w_c[fi], 5, axis=0)
        s, _ = world.intersect(origins, targets.reshape(-1, 3) - origins, occluders)
        hidden = (s.reshape(-1, 5) < 0.999).any(axis=1)
        ok[fi[hidden], ki[hidden]] = False
    noise = det.pixel_sigma * rng.standard_normal(uv.shape)
    uvn = uv + noise
    out = []
    for f in range(nf):
        ks = np.nonzero(ok[f])[0]
        dets = tuple(TagDetection(tags[k].family, tags[k].tag_id, uvn[f, k].copy()) for k in ks)
        out.append(TagDetectionsMessage(int(t_ns[f]), spec.name, dets))
    return out


def generate(scenario: Scenario, seed: int = 0, duration_s: float | None = None) -> Recording:
    """Simulate IMU, ground truth and true tag detections of ``scenario`` (no images rendered).

    ``duration_s`` shortens (or lengthens) the scenario. Deterministic for a seed.
    """
    dur = scenario.duration_s if duration_s is None else float(duration_s)
    if not (np.isfinite(dur) and dur > 0):
        raise ScenarioError(f"{scenario.source}: duration_s must be > 0, got {duration_s!r}")
    if dur != scenario.duration_s:
        longer = dur > scenario.duration_s
        scenario = replace(scenario, duration_s=dur)
        if longer:  # the trajectory may now leave the room
            check_scenario(scenario)
    world = build_world(scenario.world, scenario.source)
    motion = make_motion(scenario)
    t_imu = imu_times_ns(scenario)
    ms = motion.evaluate(seconds(scenario, t_imu))
    clean = clean_imu(t_imu, ms, scenario.gravity)
    series = corrupt_imu(
        clean, scenario.imu.errors, scenario.imu.rate_hz, np.random.default_rng([seed, _STREAM_IMU])
    )
    gt = GroundTruth(
        t_ns=t_imu,
        p_w_b=ms.p_w_b,
        q_w_b_xyzw=matrix_to_quat_xyzw(ms.R_w_b),
        v_w_b=ms.v_w_b,
        b_gyro=series.b_gyro,
        b_accel=series.b_accel,
    )
    e = scenario.imu.errors
    imu_cal = ImuCalibration(
        e.gyro_noise_density,
        e.gyro_random_walk,
        e.accel_noise_density,
        e.accel_random_walk,
        rate_hz=scenario.imu.rate_hz,
        gravity_magnitude=scenario.gravity,
    )
    cams = tuple(CameraCalibration(c.name, c.camera, c.T_b_c.copy(), c.rate_hz) for c in scenario.cameras)
    frames: dict[str, NDArray[np.int64]] = {}
    dets: dict[str, list[TagDetectionsMessage]] = {}
    for i, c in enumerate(scenario.cameras):
        ft = frame_times_ns(scenario, c.rate_hz)
        frames[c.name] = ft
        # an image stamped t (camera clock) shows the scene at IMU time t + time_offset_s
        T_w_c = motion.evaluate(seconds(scenario, ft) + c.time_offset_s).T_w_b() @ c.T_b_c
        dets[c.name] = _true_detections(
            world, c, T_w_c, ft, scenario, np.random.default_rng([seed, _STREAM_DETECTIONS, i])
        )
    return Recording(
        scenario=scenario,
        seed=seed,
        duration_s=dur,
        rig=SensorRig(imu_cal, cams),
        tag_map=world.tag_map,
        T_w_m=world.T_w_m,
        imu=series.measured,
        imu_clean=series.clean,
        ground_truth=gt,
        tag_detections=dets,
        frame_times_ns=frames,
        landmarks_w=world.landmarks_w,
        world=world,
        motion=motion,
    )
