"""Fuzzing every reader of tagvio (not a test module): valid inputs, mutations, and the verdict.

Shared by ``tests/io/test_fuzz_readers.py`` (a few hundred hypothesis examples) and
``benchmarks/fuzz_readers.py`` (many more, seeded). A reader given a mutated file must either
return a valid result (checked: times strictly increasing, values finite, what its contract says)
or raise a :class:`~tagvio.errors.TagvioError` whose message names the file (or the bag); any
other exception (or a printed numpy warning) is a crash, a message without the file is a bad message.

Mutations (:class:`Mutation`): byte flips, truncation, duplication or removal of a line, a numeric
field replaced by a huge, NaN, infinite or non-numeric token, a byte-order mark, an invalid UTF-8
byte, a line's fields shuffled.
"""

from __future__ import annotations

import random
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.errors import TagvioError

__all__ = ["KINDS", "TARGETS", "TOKENS", "Mutation", "Prepared", "Target", "Verdict", "apply", "judge",
           "random_mutations"]

KINDS = ("flip", "truncate", "dup_line", "drop_line", "number", "bom", "bad_utf8", "swap_fields")
TOKENS = ("1e308", "-1.26e302", "1e999", "nan", "NaN", "-inf", ".inf", "abc", "", "99999999999999999999999",
          "-1", "0", "0x1F", "1,5", "[]", "{", "'", "~", "2e-320", "9223372036854775808", "1" + "0" * 400)
_NUMBER = re.compile(rb"(?<![\w.])[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


@dataclass(frozen=True)
class Mutation:
    """One edit of a file's bytes: ``kind`` (one of :data:`KINDS`), ``where`` in [0, 1) (the byte,
    line or number chosen, as a fraction of their count), ``byte`` (a flip's XOR mask, 1..255) and
    ``token`` (a number's replacement, from :data:`TOKENS`)."""

    kind: str
    where: float
    byte: int = 1
    token: str = "nan"


def _pick(n: int, where: float) -> int:
    return min(n - 1, int(where * n))


def apply(data: bytes, mutations: Sequence[Mutation]) -> bytes:
    """``data`` with ``mutations`` applied in order."""
    for m in mutations:
        data = _apply1(data, m)
    return data


def _apply1(data: bytes, m: Mutation) -> bytes:
    if m.kind == "flip" and data:
        i = _pick(len(data), m.where)
        return data[:i] + bytes([data[i] ^ (m.byte or 1)]) + data[i + 1:]
    if m.kind == "truncate":
        return data[: int(m.where * len(data))]
    if m.kind == "bom":
        return b"\xef\xbb\xbf" + data
    if m.kind == "bad_utf8" and data:
        i = _pick(len(data), m.where)
        return data[:i] + b"\xff" + data[i + 1:]
    lines = data.split(b"\n")
    if m.kind in ("dup_line", "drop_line", "swap_fields") and lines:
        i = _pick(len(lines), m.where)
        if m.kind == "dup_line":
            return b"\n".join([*lines[:i + 1], lines[i], *lines[i + 1:]])
        if m.kind == "drop_line":
            return b"\n".join(lines[:i] + lines[i + 1:])
        sep = b"," if b"," in lines[i] else b" "
        fields = lines[i].split(sep)
        if len(fields) > 1:
            j = m.byte % (len(fields) - 1)
            fields[j], fields[j + 1] = fields[j + 1], fields[j]
        return b"\n".join([*lines[:i], sep.join(fields), *lines[i + 1:]])
    if m.kind == "number":
        found = list(_NUMBER.finditer(data))
        if found:
            hit = found[_pick(len(found), m.where)]
            return data[: hit.start()] + m.token.encode() + data[hit.end():]
    return data


def random_mutations(rng: random.Random, max_n: int = 3) -> list[Mutation]:
    """1 to ``max_n`` random mutations (the benchmark's generator; tests draw them with hypothesis)."""
    return [Mutation(rng.choice(KINDS), rng.random(), rng.randint(1, 255), rng.choice(TOKENS))
            for _ in range(rng.randint(1, max_n))]


# ------------------------------------------------------------------------------------ valid inputs

T0 = 1_403_715_273_262_142_976


def _rig() -> Any:
    from tagvio.geometry.camera import PinholeCamera
    from tagvio.geometry.lie import se3_exp
    from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig

    cam = PinholeCamera(64, 48, 60.0, 61.0, 31.5, 23.5, "radtan", (-0.28, 0.07, 1.9e-4, 1.8e-5))
    return SensorRig(ImuCalibration(1.7e-4, 1.9e-5, 2e-3, 3e-3, 200.0),
                     (CameraCalibration("cam0", cam, se3_exp(np.array([0.01, -0.02, 0.03, 0.1, 0.2, -0.05])),
                                        20.0, 1234),
                      CameraCalibration("cam1", cam, se3_exp(np.array([0.01, -0.02, 0.03, 0.0, 0.1, 0.0])),
                                        20.0, 0)))


def _recording() -> dict[str, Any]:
    from tagvio.geometry.lie import matrix_to_quat_xyzw, se3_exp
    from tagvio.io.records import GroundTruth, ImuData, TagDetection, TagDetectionsMessage
    from tagvio.io.tagmap import TagMap, TagSpec

    rng = np.random.default_rng(7)
    n_imu, n_img = 40, 4
    t_imu = T0 + np.arange(n_imu, dtype=np.int64) * 5_000_000
    gyro = rng.normal(scale=0.5, size=(n_imu, 3))
    imu = ImuData(t_imu, gyro, rng.normal(scale=2.0, size=(n_imu, 3)) + np.array([0.0, 0.0, 9.81]))
    t_img = T0 + np.arange(n_img, dtype=np.int64) * 50_000_000 + 7
    tags = [TagDetectionsMessage(int(t), "cam0", tuple(TagDetection("tag36h11", i, rng.uniform(0, 63, (4, 2)))
                                                         for i in range(k % 3))) for k, t in enumerate(t_img)]
    T = se3_exp(rng.normal(scale=0.3, size=(10, 6)))
    gt = GroundTruth(T0 + np.arange(10, dtype=np.int64) * 20_000_000, T[:, :3, 3],
                     matrix_to_quat_xyzw(T[:, :3, :3]), rng.normal(size=(10, 3)), rng.normal(size=(10, 3)),
                     rng.normal(size=(10, 3)))
    tag_map = TagMap((TagSpec("tag36h11", 0, 0.088, se3_exp(np.array([0.1, 0, 0, 1.0, 2.0, 0.5]))),
                      TagSpec("tag36h11", 1, 0.088, se3_exp(np.array([0, 0.1, 0, 1.2, 2.0, 0.5])),
                              position_sigma_m=(0.01, 0.01, 0.02), rotation_sigma_rad=(0.01, 0.01, 0.01))))
    images = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(n_img)]
    return {"imu": imu, "t_img": t_img, "tags": tags, "gt": gt, "tag_map": tag_map, "images": images}


def _euroc(root: Path) -> Path:
    from tagvio.io.euroc_writer import EurocWriter

    r = _recording()
    with EurocWriter(root / "mav0") as w:
        w.write_rig(_rig())
        w.write_imu(r["imu"])
        for k, t in enumerate(r["t_img"]):
            w.add_image("cam0", int(t), r["images"][k])
            w.add_tag_detections(r["tags"][k])
        w.write_ground_truth(r["gt"])
        w.write_tag_map(r["tag_map"])
    return root


def _bag(root: Path, fmt: str) -> Path:
    from tagvio.io.bag import BagWriter

    r = _recording()
    path = root / ("rec.bag" if fmt == "rosbag1" else f"rec_{fmt}")
    with BagWriter(path, fmt) as w:  # type: ignore[arg-type]
        w.write_rig(_rig())
        w.write_tag_map(r["tag_map"])
        w.write_imu(r["imu"])
        for k, t in enumerate(r["t_img"]):
            w.add_image("cam0", int(t), r["images"][k])
            w.add_tag_detections(r["tags"][k])
        w.write_ground_truth(r["gt"])
    return path


RUN_CONFIG = """\
mode: tags
cameras: [cam0]
source:
  sync_tolerance_ms: 0.5
  on_disorder: sort
  max_gyro_rad_s: 40
  topics: {imu: /imu0, images: {cam0: /cam0/image_raw}}
frontend: {detections: auto, families: [tag36h11], quad_decimate: 2.0, tag_full_frame_interval: 5}
estimator: {batch_size: 12, pixel_sigma_px: 0.7}
evaluation: {align: posyaw, max_diff_ms: 5}
output: {static_every_frames: 7}
"""


# ------------------------------------------------------------------------------------ checks of results

def _increasing(t: Any, what: str) -> None:
    t = np.asarray(t)
    assert t.dtype == np.int64, f"{what}: times are {t.dtype}"
    assert np.all(np.diff(t) > 0), f"{what}: times not strictly increasing"


def _finite(*arrays: Any) -> None:
    for a in arrays:
        assert np.all(np.isfinite(np.asarray(a, dtype=np.float64))), "non-finite values in a result"


def _check_imu(imu: Any, what: str) -> None:
    _increasing(imu.t_ns, what)
    _finite(imu.gyro, imu.accel)
    within = np.all(np.abs(imu.gyro) <= 100.0) and np.all(np.abs(imu.accel) <= 1000.0)
    assert within, f"{what}: IMU beyond limits"


def _consume(stream: Any) -> None:
    """Every record of a stream, images decoded (their errors are skips: TagvioError naming the image)."""
    from tagvio.io.records import ImageMessage

    last = -(2**63)
    for rec in stream:
        assert rec.t_ns >= last, "stream out of time order"
        last = rec.t_ns
        if isinstance(rec, ImageMessage):
            try:
                img = rec.image()
            except TagvioError as exc:
                if rec.source and rec.source.split("#")[0].removeprefix("bag:") not in str(exc):
                    raise AssertionError(f"image error without the image: {exc}") from None
                continue
            assert img.dtype == np.uint8 and img.ndim == 2


def _read_euroc(root: Path) -> None:
    from tagvio.io.euroc import EurocDataset

    ds = EurocDataset.open(root)
    _check_imu(ds.imu(), "imu")
    for cam in ds.camera_names:
        _increasing(ds.image_times(cam), "image times")
        for msg in ds.tag_detections(cam) or []:
            for d in msg.detections:
                _finite(d.corners)
    gt = ds.ground_truth()
    if gt is not None:
        _increasing(gt.t_ns, "ground truth")
        _finite(gt.p_w_b)
    _consume(ds.stream(ground_truth=True))


def _read_bag(path: Path) -> None:
    from tagvio.io.bag import BagSource

    src = BagSource(path)
    _check_imu(src.imu(), "bag imu")
    _consume(src.stream(ground_truth=True))
    gt = src.ground_truth()
    if gt is not None:
        _finite(gt.p_w_b, gt.q_w_b_xyzw)
    for cam in src.camera_names:
        for msg in src.tag_detections(cam) or []:
            for d in msg.detections:
                _finite(d.corners)


def _read_camera_yaml(path: Path) -> None:
    from tagvio.io.calibration import read_euroc_camera

    c = read_euroc_camera(path)
    assert c.camera.width > 0 and c.camera.height > 0
    _finite(c.T_b_c, [c.camera.fx, c.camera.fy, c.camera.cx, c.camera.cy])


def _read_imu_yaml(path: Path) -> None:
    from tagvio.io.calibration import read_euroc_imu

    imu = read_euroc_imu(path)
    _finite(imu.T_b_s, [imu.gyro_noise_density, imu.accel_noise_density, imu.rate_hz])


def _read_camchain(path: Path) -> None:
    from tagvio.io.kalibr import read_kalibr_camchain

    for c in read_kalibr_camchain(path):
        _finite(c.T_b_c)


def _read_kalibr_imu(path: Path) -> None:
    from tagvio.io.kalibr import read_kalibr_imu

    _finite(read_kalibr_imu(path).T_b_s)


def _read_tags(path: Path) -> None:
    from tagvio.io.tagmap import read_tag_map

    for t in read_tag_map(path).tags:
        assert t.size > 0
        _finite(t.T_m_t)


def _write_aprilgrid(p: Path) -> None:
    from tagvio.io.aprilgrid import AprilGrid, write_aprilgrid

    write_aprilgrid(p, AprilGrid(6, 6, 0.088, 0.3))


def _read_run_config(path: Path) -> None:
    from tagvio.pipeline.config import RunConfig, load_run_config

    cfg = load_run_config(path)
    assert RunConfig.from_dict(cfg.to_dict(), source=cfg.origin) == cfg  # valid means it round-trips


def _read_scenario(path: Path) -> None:
    from tagvio.sim.scenario import load_scenario

    sc = load_scenario(path)
    assert sc.duration_s > 0


def _read_trajectory(path: Path) -> None:
    from tagvio.io.trajectory import read_trajectory

    traj = read_trajectory(path)
    _increasing(traj.t_ns, "trajectory")
    _finite(traj.p, traj.q_xyzw)


# ------------------------------------------------------------------------------------ targets

@dataclass(frozen=True)
class Target:
    """A reader under fuzzing: ``build(dir)`` writes a valid input and returns (the file to mutate,
    the path the reader opens); ``read(path)`` reads and checks it (raising what the reader raises).
    ``area``: the part of tagvio the reader belongs to (``inputs``, ``trajectory``, ``sim``)."""

    name: str
    build: Callable[[Path], tuple[Path, Path]]
    read: Callable[[Path], None]
    area: str = "inputs"


def _in_euroc(rel: str) -> Callable[[Path], tuple[Path, Path]]:
    def build(d: Path) -> tuple[Path, Path]:
        root = _euroc(d / "ds")
        return root / rel, root
    return build


def _single(name: str, write: Callable[[Path], None]) -> Callable[[Path], tuple[Path, Path]]:
    def build(d: Path) -> tuple[Path, Path]:
        p = d / name
        write(p)
        return p, p
    return build


def _bag_build(fmt: str) -> Callable[[Path], tuple[Path, Path]]:
    def build(d: Path) -> tuple[Path, Path]:
        path = _bag(d, fmt)
        if fmt == "rosbag1":
            return path, path
        storage = next(f for f in path.iterdir() if f.suffix in (".db3", ".mcap"))
        return storage, path
    return build


def _write_camera_yaml(p: Path) -> None:
    from tagvio.io.calibration import write_euroc_camera

    write_euroc_camera(p, _rig().cameras[0])


def _write_imu_yaml(p: Path) -> None:
    from tagvio.io.calibration import write_euroc_imu

    write_euroc_imu(p, _rig().imu)


def _write_camchain(p: Path) -> None:
    from tagvio.io.kalibr import write_kalibr_camchain

    write_kalibr_camchain(p, _rig().cameras)


def _write_kalibr_imu(p: Path) -> None:
    from tagvio.io.kalibr import write_kalibr_imu

    write_kalibr_imu(p, _rig().imu)


def _write_tags(p: Path) -> None:
    from tagvio.io.tagmap import write_tag_map

    write_tag_map(p, _recording()["tag_map"])


def _write_scenario(p: Path) -> None:
    from tagvio.sim.scenario import SCENARIO_DIR

    p.write_text((SCENARIO_DIR / "default.yaml").read_text())


def _bag_side_car(name: str) -> Callable[[Path], tuple[Path, Path]]:
    def build(d: Path) -> tuple[Path, Path]:
        path = _bag(d, "rosbag1")
        return path.with_name(path.name + ".calibration") / name, path
    return build


def _write_trajectory(fmt: str) -> Callable[[Path], None]:
    def write(p: Path) -> None:
        from tagvio.io.trajectory import Trajectory, write_trajectory

        gt = _recording()["gt"]
        write_trajectory(p, Trajectory(gt.t_ns, gt.p_w_b, gt.q_w_b_xyzw), fmt)
    return write


TARGETS: tuple[Target, ...] = (
    Target("euroc imu0/data.csv", _in_euroc("mav0/imu0/data.csv"), _read_euroc),
    Target("euroc cam0/data.csv", _in_euroc("mav0/cam0/data.csv"), _read_euroc),
    Target("euroc tag_detections.csv", _in_euroc("mav0/cam0/tag_detections.csv"), _read_euroc),
    Target("euroc ground truth csv", _in_euroc("mav0/state_groundtruth_estimate0/data.csv"), _read_euroc),
    Target("euroc imu0/sensor.yaml", _in_euroc("mav0/imu0/sensor.yaml"), _read_euroc),
    Target("euroc cam0/sensor.yaml", _single("sensor.yaml", _write_camera_yaml), _read_camera_yaml),
    Target("euroc imu sensor.yaml", _single("sensor.yaml", _write_imu_yaml), _read_imu_yaml),
    Target("tags.yaml", _single("tags.yaml", _write_tags), _read_tags),
    Target("aprilgrid.yaml", _single("aprilgrid.yaml", _write_aprilgrid), _read_tags),
    Target("run config", _single("run.yaml", lambda p: p.write_text(RUN_CONFIG)), _read_run_config),
    Target("kalibr camchain.yaml", _single("camchain.yaml", _write_camchain), _read_camchain),
    Target("kalibr imu.yaml", _single("imu.yaml", _write_kalibr_imu), _read_kalibr_imu),
    Target("ros1 bag", _bag_build("rosbag1"), _read_bag),
    Target("bag side-car topics.yaml", _bag_side_car("topics.yaml"), _read_bag),
    Target("bag side-car camchain.yaml", _bag_side_car("camchain.yaml"), _read_bag),
    Target("ros2 sqlite3 bag", _bag_build("rosbag2"), _read_bag),
    Target("ros2 mcap bag", _bag_build("mcap"), _read_bag),
    Target("scenario yaml", _single("scenario.yaml", _write_scenario), _read_scenario, "sim"),
    Target("tum trajectory", _single("traj.tum", _write_trajectory("tum")), _read_trajectory, "trajectory"),
    Target("euroc trajectory", _single("traj.csv", _write_trajectory("euroc")), _read_trajectory,
           "trajectory"),
    Target("kitti trajectory", _single("traj.kitti", _write_trajectory("kitti")), _read_trajectory,
           "trajectory"),
)


# ------------------------------------------------------------------------------------ verdicts

@dataclass(frozen=True)
class Verdict:
    """``outcome``: ``"valid"``, ``"error"`` (a TagvioError naming the file), ``"bad_message"`` (a
    TagvioError not naming it) or ``"crash"`` (any other exception); ``detail``: type and message."""

    outcome: str
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.outcome in ("valid", "error")


class Prepared:
    """A target's valid input, built once; :meth:`run` copies it, writes the mutated bytes, reads."""

    def __init__(self, target: Target, base: Path) -> None:
        self.target = target
        self.base = base / re.sub(r"\W+", "_", target.name)
        self.base.mkdir(parents=True)
        mutated, opened = target.build(self.base)
        self.rel_mutated = mutated.relative_to(self.base)
        self.rel_opened = opened.relative_to(self.base)
        self.data = mutated.read_bytes()

    def run(self, mutations: Sequence[Mutation]) -> Verdict:
        work = Path(tempfile.mkdtemp(prefix="fuzz-"))
        try:
            shutil.copytree(self.base, work, dirs_exist_ok=True)
            (work / self.rel_mutated).write_bytes(apply(self.data, mutations))
            return judge(self.target, work / self.rel_opened, work / self.rel_mutated)
        finally:
            shutil.rmtree(work, ignore_errors=True)


def judge(target: Target, opened: Path, mutated: Path) -> Verdict:
    """Read ``opened`` with ``target`` and classify what happened (a numpy RuntimeWarning, which
    would be printed, counts as a crash: the library never prints)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            target.read(opened)
    except TagvioError as exc:
        msg = str(exc)
        named = str(mutated) in msg or str(opened) in msg or mutated.name in msg
        return Verdict("error" if named else "bad_message", f"{type(exc).__name__}: {msg[:300]}")
    except AssertionError as exc:  # a "valid" result that is not
        return Verdict("crash", f"invalid result: {exc}")
    except Exception as exc:
        return Verdict("crash", f"{type(exc).__name__}: {str(exc)[:300]}")
    return Verdict("valid")
