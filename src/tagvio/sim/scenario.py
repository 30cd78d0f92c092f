"""Scenario files: YAML -> :class:`~tagvio.sim.spec.Scenario`, with strict validation.

A scenario is data: the built-in ones live in ``sim/scenarios/*.yaml`` and can be copied and edited.
``extends: NAME`` starts from another scenario (mappings merge key by key, lists are replaced).
Unknown keys, impossible values (rates, sizes), overlapping tags and cameras that see nothing are
reported as :class:`~tagvio.errors.ScenarioError` naming the file and the key, before anything is
rendered. Angles are degrees in the files, radians in the dataclasses.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.errors import ScenarioError
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.yamlio import load_yaml
from tagvio.sim.imu import ImuErrorModel
from tagvio.sim.motion import Sinusoid, SmoothSignal
from tagvio.sim.scenario_schema import CAMERA_PRESETS, DISTORTION_NAMES, FieldReader
from tagvio.sim.spec import (
    BoxSpec,
    CameraSpec,
    DetectionSpec,
    GridSpec,
    ImuSpec,
    RenderSpec,
    RoomSpec,
    Scenario,
    TagPlacement,
    TrajectorySpec,
    WorldSpec,
)

__all__ = ["CAMERA_PRESETS", "SCENARIOS", "load_scenario", "scenario_from_dict", "scenario_path"]


SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
SCENARIOS = ("default", "tags-sparse", "no-tags", "fast", "long", "stereo")


def scenario_path(name_or_path: str | Path) -> Path:
    """The YAML file of a built-in scenario name or a path."""
    p = Path(name_or_path)
    if str(name_or_path) in SCENARIOS or (not p.suffix and (SCENARIO_DIR / f"{name_or_path}.yaml").is_file()):
        return SCENARIO_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        raise ScenarioError(
            f"scenario {str(name_or_path)!r} is neither a built-in name ({', '.join(SCENARIOS)}) "
            f"nor an existing file"
        )
    return p


def _read_raw(path: Path, depth: int = 0) -> dict[str, Any]:
    raw = load_yaml(path, error=ScenarioError)  # names file and line; rejects repeated keys
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path}: a scenario file must be a YAML mapping")
    base = raw.pop("extends", None)
    if base is None:
        return raw
    if depth > 8:
        raise ScenarioError(f"{path}: extends: chain too deep (a cycle?)")
    base_path = scenario_path(base) if str(base) in SCENARIOS else (path.parent / str(base))
    if not base_path.is_file():
        base_path = scenario_path(base)
    return _merge(_read_raw(base_path, depth + 1), raw)


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _apply_overrides(raw: dict[str, Any], overrides: Mapping[str, Any], ctx: FieldReader) -> dict[str, Any]:
    out = copy.deepcopy(raw)
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        node = out
        for k in keys[:-1]:
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ctx.err(dotted, f"cannot override inside {k!r}, which is not a mapping")
            node = nxt
        node[keys[-1]] = value
    return out


def load_scenario(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a built-in scenario by name or a YAML file; ``overrides`` maps dotted keys to values
    (``{"imu.noise": False, "duration_s": 10}``) applied before validation."""
    path = scenario_path(name_or_path)
    raw = _read_raw(path)
    ctx = FieldReader(str(path))
    if overrides:
        raw = _apply_overrides(raw, overrides, ctx)
    return scenario_from_dict(raw, source=str(path))


def _signal(d: Any, where: str, ctx: FieldReader, scale: float) -> SmoothSignal:
    if isinstance(d, int | float) and not isinstance(d, bool):
        return SmoothSignal(base=float(d) * scale)
    m = ctx.mapping(d, where, {"base", "rate", "terms"})
    terms = []
    for i, t in enumerate(m.get("terms") or []):
        path = f"{where}.terms[{i}]"
        if isinstance(t, Mapping):
            tm = ctx.mapping(
                t, path, {"amplitude", "frequency_hz", "phase_deg"}, {"amplitude", "frequency_hz"}
            )
            vals = (tm["amplitude"], tm["frequency_hz"], tm.get("phase_deg", 0.0))
        else:
            if not isinstance(t, list) or len(t) not in (2, 3):
                raise ctx.err(path, f"expected [amplitude, frequency_hz, phase_deg], got {t!r}")
            vals = (t[0], t[1], t[2] if len(t) == 3 else 0.0)
        amp, freq, ph = ctx.vec3(list(vals), path)
        if freq < 0 or freq > 50:
            raise ctx.err(path, f"frequency {freq:g} Hz is outside 0..50 Hz")
        terms.append(Sinusoid(amp * scale, freq, np.deg2rad(ph)))
    return SmoothSignal(
        base=ctx.num(m, "base", where, 0.0) * scale,
        rate=ctx.num(m, "rate", where, 0.0) * scale,
        terms=tuple(terms),
    )


def _trajectory(d: Any, ctx: FieldReader) -> TrajectorySpec:
    keys = {"x", "y", "z", "yaw_deg", "pitch_deg", "roll_deg", "static_s", "ramp_s"}
    m = ctx.mapping(d, "trajectory", keys)
    deg = np.pi / 180.0
    static = ctx.num(m, "static_s", "trajectory", 0.0, lo=0.0)
    return TrajectorySpec(
        x=_signal(m.get("x", 0.0), "trajectory.x", ctx, 1.0),
        y=_signal(m.get("y", 0.0), "trajectory.y", ctx, 1.0),
        z=_signal(m.get("z", 1.5), "trajectory.z", ctx, 1.0),
        yaw=_signal(m.get("yaw_deg", 0.0), "trajectory.yaw_deg", ctx, deg),
        pitch=_signal(m.get("pitch_deg", 0.0), "trajectory.pitch_deg", ctx, deg),
        roll=_signal(m.get("roll_deg", 0.0), "trajectory.roll_deg", ctx, deg),
        static_s=static,
        ramp_s=ctx.num(m, "ramp_s", "trajectory", 1.0, lo=0.0),
    )


def _world(d: Any, ctx: FieldReader) -> WorldSpec:
    m = ctx.mapping(d, "world", {"seed", "texel_size", "room", "boxes", "tags", "grids", "tag_map_frame"})
    room = None
    if m.get("room", {}) is not None:
        r = ctx.mapping(m.get("room"), "world.room", {"origin", "size", "ceiling"})
        size = ctx.vec3(r.get("size", [8.0, 6.0, 3.0]), "world.room.size")
        if min(size) <= 0:
            raise ctx.err("world.room.size", f"room dimensions must be positive, got {list(size)}")
        room = RoomSpec(
            ctx.vec3(r.get("origin", [-4.0, -3.0, 0.0]), "world.room.origin"),
            size,
            ctx.boolean(r, "ceiling", "world.room", True),
        )
    boxes = []
    for i, b in enumerate(m.get("boxes") or []):
        w = f"world.boxes[{i}]"
        bm = ctx.mapping(b, w, {"name", "center", "size", "yaw_deg"}, {"name", "center", "size"})
        size = ctx.vec3(bm["size"], f"{w}.size")
        if min(size) <= 0:
            raise ctx.err(f"{w}.size", f"box dimensions must be positive, got {list(size)}")
        boxes.append(
            BoxSpec(
                str(bm["name"]),
                ctx.vec3(bm["center"], f"{w}.center"),
                size,
                np.deg2rad(ctx.num(bm, "yaw_deg", w, 0.0)),
            )
        )
    tags = []
    for i, t in enumerate(m.get("tags") or []):
        w = f"world.tags[{i}]"
        tm = ctx.mapping(
            t,
            w,
            {"family", "id", "size", "plane", "center", "angle_deg"},
            {"family", "id", "size", "plane", "center"},
        )
        if not isinstance(tm["id"], int) or isinstance(tm["id"], bool):
            raise ctx.err(f"{w}.id", f"expected an integer, got {tm['id']!r}")
        tags.append(
            TagPlacement(
                str(tm["family"]),
                tm["id"],
                ctx.num(tm, "size", w, lo=0.0, lo_open=True),
                str(tm["plane"]),
                ctx.vec2(tm["center"], f"{w}.center"),
                np.deg2rad(ctx.num(tm, "angle_deg", w, 0.0)),
            )
        )
    grids = []
    for i, g in enumerate(m.get("grids") or []):
        w = f"world.grids[{i}]"
        gm = ctx.mapping(
            g,
            w,
            {"family", "rows", "cols", "size", "spacing", "plane", "corner", "first_id"},
            {"family", "rows", "cols", "size", "spacing", "plane", "corner"},
        )
        for k in ("rows", "cols", "first_id"):
            if k in gm and (not isinstance(gm[k], int) or gm[k] < (0 if k == "first_id" else 1)):
                raise ctx.err(f"{w}.{k}", f"expected a positive integer, got {gm[k]!r}")
        grids.append(
            GridSpec(
                str(gm["family"]),
                gm["rows"],
                gm["cols"],
                ctx.num(gm, "size", w, lo=0.0, lo_open=True),
                ctx.num(gm, "spacing", w, lo=0.0),
                str(gm["plane"]),
                ctx.vec2(gm["corner"], f"{w}.corner"),
                int(gm.get("first_id", 0)),
            )
        )
    seed = m.get("seed", 0)
    if not isinstance(seed, int):
        raise ctx.err("world.seed", f"expected an integer, got {seed!r}")
    return WorldSpec(
        seed=seed,
        texel_size=ctx.num(m, "texel_size", "world", 0.004, lo=1e-4, hi=0.1),
        room=room,
        boxes=tuple(boxes),
        tags=tuple(tags),
        grids=tuple(grids),
        tag_map_frame=str(m.get("tag_map_frame", "world")),
    )


def _imu(d: Any, ctx: FieldReader) -> ImuSpec:
    vec_keys = {
        "initial_gyro_bias",
        "initial_accel_bias",
        "gyro_scale",
        "gyro_misalignment",
        "accel_scale",
        "accel_misalignment",
    }
    num_keys = {
        "gyroscope_noise_density": "gyro_noise_density",
        "gyroscope_random_walk": "gyro_random_walk",
        "accelerometer_noise_density": "accel_noise_density",
        "accelerometer_random_walk": "accel_random_walk",
        "initial_gyro_bias_sigma": "initial_gyro_bias_sigma",
        "initial_accel_bias_sigma": "initial_accel_bias_sigma",
    }
    m = ctx.mapping(d, "imu", {"rate_hz", "noise", "bias_walk", *vec_keys, *num_keys})
    defaults = ImuErrorModel()
    kw: dict[str, Any] = {}
    for k, attr in num_keys.items():
        kw[attr] = ctx.num(m, k, "imu", getattr(defaults, attr), lo=0.0)
    for k in vec_keys:
        if m.get(k) is not None:
            kw[k] = ctx.vec3(m[k], f"imu.{k}")
    kw["noise"] = ctx.boolean(m, "noise", "imu", True)
    kw["bias_walk"] = ctx.boolean(m, "bias_walk", "imu", True)
    rate = ctx.num(m, "rate_hz", "imu", 200.0, lo=1.0, hi=10000.0)
    return ImuSpec(rate_hz=rate, errors=ImuErrorModel(**kw))


def _camera(d: Any, i: int, ctx: FieldReader, imu_rate: float) -> CameraSpec:
    w = f"cameras[{i}]"
    keys = {
        "name",
        "preset",
        "resolution",
        "intrinsics",
        "distortion_model",
        "distortion_coefficients",
        "T_b_c",
        "rate_hz",
        "time_offset_s",
    }
    m = ctx.mapping(d, w, keys)
    preset = m.pop("preset", None)
    if preset is not None:
        if preset not in CAMERA_PRESETS:
            raise ctx.err(f"{w}.preset", f"unknown preset {preset!r}; use one of {sorted(CAMERA_PRESETS)}")
        m = {**CAMERA_PRESETS[preset], **m}
    for k in ("resolution", "intrinsics", "T_b_c"):
        if k not in m:
            raise ctx.err(f"{w}.{k}", "missing (give it or a preset)")
    name = str(m.get("name", f"cam{i}"))
    res = ctx.vec2(m["resolution"], f"{w}.resolution")
    if min(res) < 8 or max(res) > 8192 or any(r != int(r) for r in res):
        raise ctx.err(f"{w}.resolution", f"expected [width, height] in pixels, got {m['resolution']!r}")
    fu, fv, cu, cv = ctx.vec(m["intrinsics"], f"{w}.intrinsics", 4)
    if fu <= 0 or fv <= 0:
        raise ctx.err(f"{w}.intrinsics", "focal lengths must be positive")
    dm = str(m.get("distortion_model", "none"))
    if dm not in DISTORTION_NAMES:
        raise ctx.err(f"{w}.distortion_model", f"unknown model {dm!r}; use one of {sorted(DISTORTION_NAMES)}")
    coeffs = m.get("distortion_coefficients", [])
    if not isinstance(coeffs, list):
        raise ctx.err(f"{w}.distortion_coefficients", "expected a list of numbers")
    coeffs_t = ctx.vec(coeffs, f"{w}.distortion_coefficients", len(coeffs))
    try:
        cam = PinholeCamera(int(res[0]), int(res[1]), fu, fv, cu, cv, DISTORTION_NAMES[dm], coeffs_t)
    except Exception as exc:
        raise ctx.err(w, f"invalid camera model: {exc}") from exc
    T = m["T_b_c"]
    flat = [x for row in T for x in row] if isinstance(T, list) and T and isinstance(T[0], list) else T
    T_b_c = np.asarray(ctx.vec(flat, f"{w}.T_b_c", 16)).reshape(4, 4)
    R = T_b_c[:3, :3]
    if (
        not np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0
        or not np.allclose(T_b_c[3], [0, 0, 0, 1])
    ):
        raise ctx.err(f"{w}.T_b_c", "not a rigid transform (rotation must be orthonormal, last row 0 0 0 1)")
    rate = ctx.num(m, "rate_hz", w, 20.0, lo=0.0, lo_open=True)
    if rate > imu_rate:
        raise ctx.err(
            f"{w}.rate_hz",
            f"camera rate {rate:g} Hz exceeds the IMU rate {imu_rate:g} Hz; "
            f"frames must lie between IMU samples",
        )
    offset = ctx.num(m, "time_offset_s", w, 0.0, lo=-0.5, hi=0.5)
    return CameraSpec(name, cam, T_b_c, rate, offset)


def _dataclass_from(cls: type, d: Any, where: str, ctx: FieldReader) -> Any:
    defaults = cls()
    fields = {f for f in defaults.__dataclass_fields__}
    m = ctx.mapping(d, where, fields)
    kw: dict[str, Any] = {}
    for k, v in m.items():
        dv = getattr(defaults, k)
        if isinstance(dv, bool):
            kw[k] = ctx.boolean(m, k, where, dv)
        elif isinstance(dv, int):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ctx.err(f"{where}.{k}", f"expected a positive integer, got {v!r}")
            kw[k] = v
        else:
            kw[k] = ctx.num(m, k, where, lo=0.0)
    return cls(**kw)


def scenario_from_dict(raw: Mapping[str, Any], source: str = "<memory>") -> Scenario:
    """Validate a parsed scenario mapping (see the built-in files for the keys)."""
    ctx = FieldReader(source)
    top = {
        "name",
        "description",
        "duration_s",
        "start_time_ns",
        "gravity",
        "trajectory",
        "world",
        "imu",
        "cameras",
        "render",
        "detections",
    }
    m = ctx.mapping(raw, "", top, {"trajectory", "cameras"})
    duration = ctx.num(m, "duration_s", "", 30.0, lo=0.0, lo_open=True)
    if duration > 24 * 3600:
        raise ctx.err("duration_s", f"{duration:g} s is longer than a day")
    start = m.get("start_time_ns", 1_000_000_000_000)
    if not isinstance(start, int) or start < 0:
        raise ctx.err("start_time_ns", f"expected a non-negative integer, got {start!r}")
    imu = _imu(m.get("imu"), ctx)
    cams_raw = m.get("cameras")
    if not isinstance(cams_raw, list) or not cams_raw:
        raise ctx.err("cameras", "expected a list of at least one camera")
    cams = tuple(_camera(c, i, ctx, imu.rate_hz) for i, c in enumerate(cams_raw))
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise ctx.err("cameras", f"camera names must be unique, got {names}")
    render = _dataclass_from(RenderSpec, m.get("render"), "render", ctx)
    for c in cams:
        if render.exposure_time_s >= 1.0 / c.rate_hz:
            raise ctx.err(
                "render.exposure_time_s",
                f"{render.exposure_time_s:g} s is not shorter than the frame "
                f"period of {c.name} ({1.0 / c.rate_hz:g} s)",
            )
    scen = Scenario(
        name=str(m.get("name", Path(source).stem)),
        description=str(m.get("description", "")),
        duration_s=duration,
        trajectory=_trajectory(m.get("trajectory"), ctx),
        world=_world(m.get("world"), ctx),
        imu=imu,
        cameras=cams,
        render=render,
        detections=_dataclass_from(DetectionSpec, m.get("detections"), "detections", ctx),
        start_time_ns=start,
        gravity=ctx.num(m, "gravity", "", 9.81, lo=0.0),
        source=source,
    )
    from tagvio.sim.checks import check_scenario

    check_scenario(scen)
    return scen
