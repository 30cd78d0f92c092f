"""Preparing a run: open the input, assemble the rig and the tag map, decide where tag detections
come from, and check it all before anything is written.

Every problem found here is a :class:`~tagvio.errors.TagvioError` naming the path, camera or key
at fault and what to do, raised before the output folder is touched.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

from tagvio.errors import (
    CalibrationError,
    ConfigError,
    DatasetError,
    ImuCalibrationError,
    TagMapError,
    TagvioError,
)
from tagvio.estimator.config import EstimatorConfig
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig, read_euroc_imu
from tagvio.io.euroc import IMU_TAIL_S, EurocDataset
from tagvio.io.imu_checks import ImuLimits
from tagvio.io.kalibr import read_kalibr_camchain, read_kalibr_imu
from tagvio.io.source import Source, open_source, source_kind
from tagvio.io.tagmap import TagMap, read_tag_map
from tagvio.io.trajectory import Trajectory
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.families import FamilyRule, check_families_key
from tagvio.pipeline.source_checks import check_first_images, check_topic_keys, check_topics_match_calibration

__all__ = ["DEFAULT_FAMILIES", "RunSetup", "prepare_run"]

T = TypeVar("T")

DEFAULT_FAMILIES: tuple[str, ...] = ("tag36h11",)


@dataclass(frozen=True)
class RunSetup:
    """Everything the run loop needs, checked.

    ``detections`` maps each camera used to ``"file"`` (recorded tag detections) or ``"images"``
    (detected by the frontend); ``families`` are the families the frontend detects; ``use_imu``
    says whether IMU samples drive the estimator (the rig has an IMU and the estimator uses it);
    ``image_clock``: cameras with recorded detections whose image list (cheap to read: a dataset
    folder's data.csv) gives the frame times, so that frames without any tag are not lost.
    ``odometry``: the poses ``T_o_b`` of ``source.topics.odometry`` (bags only), or None.
    """

    path: Path
    source: Source
    rig: SensorRig
    tag_map: TagMap | None
    tag_map_origin: str | None
    cameras: tuple[str, ...]
    detections: Mapping[str, str]
    families: tuple[str, ...]
    estimator: EstimatorConfig
    use_imu: bool
    config: RunConfig
    notes: tuple[str, ...] = ()
    image_clock: tuple[str, ...] = ()
    odometry: Trajectory | None = None
    #: recorded detections per family name as written (scanned before the run; pipeline.families)
    recorded_families: Mapping[str, int] = field(default_factory=dict)

    def effective_config(self) -> RunConfig:
        """The configuration that runs: ``config`` (file, command-line options, ``--set``) with what
        this set-up resolved: the cameras used, the estimator's (``estimate_extrinsics: all`` as
        the camera names, ``use_imu: false`` without an IMU). ``summary.json`` echoes it; a run
        with ``--config`` on it uses the same settings."""
        return replace(self.config, cameras=self.cameras, estimator=self.estimator,
                       estimate_all_extrinsics=False)


def _euroc_imu(path: Path) -> ImuCalibration | None:
    """The IMU calibration of an EuRoC folder's imu0/sensor.yaml, if it has one."""
    for mav0 in (path / "mav0", path):
        f = mav0 / "imu0" / "sensor.yaml"
        if f.is_file():
            return read_euroc_imu(f)
    return None


def _sidecar_imu(path: Path) -> ImuCalibration | None:
    """The IMU calibration of a bag's side-car folder (``<bag>.calibration/imu.yaml``), if any."""
    f = path.with_name(path.name + ".calibration") / "imu.yaml"
    return read_kalibr_imu(f) if f.is_file() else None


def _open(path: Path, config: RunConfig, rig: SensorRig | None, imu: ImuCalibration | None,
          notes: list[str]) -> Source:
    sc = config.source
    options: dict[str, Any] = {
        "on_disorder": sc.on_disorder,
        "imu_limits": ImuLimits(sc.max_gyro_rad_s, sc.max_accel_m_s2, sc.on_invalid_imu),
    }
    if rig is not None:
        options["rig"] = rig
    t = sc.topics
    euroc = source_kind(path) == "euroc"
    if t.odometry and euroc:
        raise ConfigError(f"{config.origin}: source.topics.odometry ({t.odometry}) reads a bag topic, but "
                          f"{path} is a dataset folder; run on the bag, or drop source.topics.odometry")
    if euroc and rig is None and imu is not None:
        options["imu_calibration"] = imu  # (imu0/sensor.yaml is not read)
    if euroc and config.cameras is not None:
        options["cameras"] = tuple(config.cameras)  # the other cameras' data is not read
    if not t.empty and euroc:
        notes.append(f"source.topics ({config.origin}) ignored: {path} is a dataset folder, not a bag")
    elif not t.empty:
        from tagvio.io.bag import BagTopics

        options["topics"] = BagTopics(imu=t.imu, images=dict(t.images) or None, tags=dict(t.tags) or None,
                                      ground_truth=t.ground_truth, odometry=t.odometry or "")
    elif not euroc and sc.calibration is not None and not (
            path.with_name(path.name + ".calibration") / "topics.yaml").is_file():
        # the given camchain's rostopics choose the topics (as the side-car's would)
        from tagvio.io.bag_sidecar import kalibr_topics
        from tagvio.io.bag_topics import list_topics

        imu_file = sc.imu_calibration or sc.calibration.with_name("imu.yaml")
        chosen = kalibr_topics((sc.calibration, imu_file), list_topics(path))
        if chosen is not None:
            options["topics"] = chosen
    if not euroc:
        options.update(time_source=sc.time_source, reorder_window_s=sc.reorder_window_s,
                       tf_frames=sc.tf_frames)
    if config.source.tag_pixel_offset is not None:
        if source_kind(path) == "euroc":
            notes.append(f"source.tag_pixel_offset ({config.origin}) ignored: {path} is a dataset folder, "
                         "whose tag_detections.csv corners are in the OpenCV convention")
        else:
            options["tag_pixel_offset"] = config.source.tag_pixel_offset
    try:
        return open_source(path, **options)
    except ImuCalibrationError as exc:
        if imu is not None:
            raise
        raise ImuCalibrationError(f"{exc} (tagvio run: --imu-calibration imu.yaml replaces the dataset's "
                                  "IMU calibration)") from exc
    except TagMapError as exc:  # the dataset's own tags.yaml
        raise TagMapError(f"{exc} (tagvio run: --tag-map tags.yaml replaces the dataset's tag map)") from exc
    except CalibrationError as exc:
        if rig is not None:
            raise
        raise CalibrationError(f"{exc} (tagvio run: --calibration camchain.yaml replaces the dataset's "
                               "camera calibration)") from exc


def _odometry(source: Source, config: RunConfig) -> Trajectory | None:
    """The odometry poses of ``source.topics.odometry`` (a bag's), or None."""
    if not config.source.topics.odometry:
        return None
    read = getattr(source, "odometry", None)
    traj = read() if callable(read) else None
    if traj is None:
        raise ConfigError(f"{config.origin}: source.topics.odometry ({config.source.topics.odometry}): "
                          f"{source.path} gives no odometry; name a nav_msgs/Odometry topic of the bag")
    frame = config.source.odometry_frame
    if frame is None:
        return traj  # type: ignore[no-any-return]
    return body_poses_of_odometry(traj, frame)


def body_poses_of_odometry(traj: Trajectory, frame: tuple[float, ...]) -> Trajectory:
    """The body's poses from those of the odometry's frame: ``T_o_b = T_o_odom inv(T_body_odom)``
    with ``frame`` = (x, y, z, qx, qy, qz, qw) of T_body_odom (``source.odometry_frame``), so that
    a relative motion is TagSLAM's ``T_body_odom dT_odom T_body_odom^-1``."""
    from tagvio.geometry.lie import se3_from_pos_quat_xyzw, se3_inv, se3_to_pos_quat_xyzw

    T_odom_body = se3_inv(se3_from_pos_quat_xyzw(frame[:3], frame[3:]))
    T = se3_from_pos_quat_xyzw(traj.p, traj.q_xyzw) @ T_odom_body
    p, q = se3_to_pos_quat_xyzw(T)
    return Trajectory(traj.t_ns, p, q)


def _read(what: str, reader: Callable[[Path], T], path: Path) -> T:
    """``reader(path)`` with the option that named the file prefixed to its errors."""
    try:
        return reader(path)
    except TagvioError as exc:
        raise type(exc)(f"{what}: {exc}") from exc


def _calibration_override(config: RunConfig) -> tuple[tuple[CameraCalibration, ...] | None,
                                                      ImuCalibration | None]:
    src = config.source
    cams = (_read("camera calibration (--calibration / source.calibration)", read_kalibr_camchain,
                  src.calibration) if src.calibration is not None else None)
    imu = (_read("IMU calibration (--imu-calibration / source.imu_calibration)", read_kalibr_imu,
                 src.imu_calibration) if src.imu_calibration is not None else None)
    return cams, imu


def _recorded_tag_cameras(source: Source, cameras: tuple[str, ...]) -> set[str]:
    """Cameras whose tag detections are recorded in the input (tag_detections.csv, tag topics)."""
    fn = getattr(source, "tag_detection_cameras", None)
    if callable(fn):
        return set(fn()) & set(cameras)
    topics = getattr(source, "topics", None)
    tags = getattr(topics, "tags", None)
    if isinstance(tags, Mapping):
        return set(tags) & set(cameras)
    det = getattr(source, "tag_detections", None)
    if callable(det):
        return {c for c in cameras if det(c) is not None}
    return set()


def _image_cameras(source: Source, cameras: tuple[str, ...]) -> set[str]:
    fn = getattr(source, "image_cameras", None)
    if callable(fn):
        return set(fn()) & set(cameras)
    topics = getattr(source, "topics", None)
    images = getattr(topics, "images", None)
    if isinstance(images, Mapping):
        return set(images) & set(cameras)
    times = getattr(source, "image_times", None)
    if callable(times):
        return {c for c in cameras if len(times(c)) > 0}
    names = getattr(source, "camera_names", None)
    if names is not None:
        return set(names) & set(cameras)
    return set(cameras)


def _image_clock(source: Source, detections: Mapping[str, str]) -> tuple[str, ...]:
    """Cameras with recorded detections whose image times a dataset folder lists (bags: none, as
    reading their image messages only for the stamps would cost a pass over the images)."""
    if source_kind(source.path) != "euroc":
        return ()
    times = getattr(source, "image_times", None)
    if not callable(times):
        return ()
    return tuple(c for c, how in detections.items() if how == "file" and len(times(c)) > 0)


def _has_imu_data(source: Source) -> bool:
    flag = getattr(source, "has_imu", None)
    if isinstance(flag, bool):
        return flag
    topics = getattr(source, "topics", None)
    return bool(getattr(topics, "imu", None))


def prepare_run(path: str | Path, config: RunConfig) -> RunSetup:
    """Open ``path`` (an EuRoC folder or a bag) and check it against ``config``."""
    p = Path(path).expanduser()
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder; give an EuRoC dataset folder (with mav0/) or a "
                           "ROS bag (.bag, .mcap, or a ROS 2 bag folder)")
    cam_override, imu_override = _calibration_override(config)
    rig_in: SensorRig | None = None
    if cam_override is not None:
        # The given camchain replaces the sensor.yaml files or the bag's side-car camchain.yaml
        # (which then need not exist); the IMU's stays the recording's unless given too.
        try:
            imu_in = imu_override if imu_override is not None else (
                _euroc_imu(p) if source_kind(p) == "euroc" else _sidecar_imu(p))
        except ImuCalibrationError as exc:
            raise ImuCalibrationError(f"{exc} (tagvio run: --imu-calibration imu.yaml replaces the "
                                      "dataset's IMU calibration)") from exc
        rig_in = SensorRig(imu=imu_in, cameras=tuple(cam_override))
    notes: list[str] = []
    euroc = source_kind(p) == "euroc"
    source = _open(p, config, rig_in, imu_override, notes)
    base = source.rig
    base_imu = base.imu if base is not None else None
    base_cams = base.cameras if base is not None else ()
    rig = SensorRig(imu=imu_override if imu_override is not None else base_imu,
                    cameras=tuple(cam_override) if cam_override is not None else base_cams)
    if not euroc and rig.cameras and cam_override is None and imu_override is not None:
        source = _open(p, config, rig, None, notes)  # the bag decodes and checks with the run's rig
    if not rig.cameras:
        where = ("sensor.yaml files in the dataset's mav0/camN folders" if source_kind(p) == "euroc"
                 else f"camchain.yaml (and imu.yaml) in the bag's side-car folder {p}.calibration/")
        raise CalibrationError(f"{p}: no camera calibration found; give --calibration camchain.yaml "
                               f"(Kalibr), or put {where}")
    calibrated = tuple(c.name for c in rig.cameras)
    if not euroc:
        check_topic_keys(config.source.topics, calibrated)
        bag_images = getattr(getattr(source, "topics", None), "images", None) or {}
        camchain = config.source.calibration or p.with_name(p.name + ".calibration") / "camchain.yaml"
        t = config.source.topics
        chosen_by = t.origin if not t.empty else f"{p}: the topics chosen (topics.yaml or automatically)"
        check_topics_match_calibration(p, bag_images, camchain, chosen_by)
    if config.cameras is not None:
        for name in config.cameras:
            if name not in calibrated:
                looked = str(config.source.calibration or f"{p}/mav0/{name}/sensor.yaml")
                raise CalibrationError(
                    f"camera {name!r} has no calibration (looked in {looked}); calibrated cameras: "
                    f"{', '.join(calibrated)}. Give --calibration camchain.yaml with {name}, or choose "
                    f"--cameras from the calibrated ones")
        cameras = tuple(config.cameras)
    else:
        cameras = calibrated

    recorded = _recorded_tag_cameras(source, cameras)
    with_images = _image_cameras(source, cameras)
    mode = config.frontend.detections
    detections: dict[str, str] = {}
    for cam in cameras:
        if mode != "images" and cam in recorded:
            detections[cam] = "file"
        elif mode == "file":
            raise DatasetError(f"{p}: camera {cam!r} has no recorded tag detections (mav0/{cam}/"
                               "tag_detections.csv or a tag topic) but frontend.detections is 'file'; set it "
                               "to 'auto' to detect tags in the images")
        elif cam in with_images:
            detections[cam] = "images"
        else:
            others = [c for c in cameras if c != cam]
            if others:
                fix = f"leave it out with --cameras {','.join(others)}"
            elif euroc:
                fix = f"add its images (mav0/{cam}/data.csv and data/) or its tag_detections.csv"
            else:
                fix = (f"give its image or tag topic: --topics {cam}=IMAGE_TOPIC or {cam}.tags=TAG_TOPIC "
                       "(source.topics in the run configuration); `tagvio inspect` lists the bag's topics")
            raise DatasetError(f"{p}: camera {cam!r} has neither images nor tag detections; {fix}")
    if config.mode != "tags":
        blind = [c for c in cameras if c not in with_images]
        if blind:
            seeing = [c for c in cameras if c not in blind]
            which = (f"camera {blind[0]!r} has" if len(blind) == 1
                     else f"cameras {', '.join(repr(c) for c in blind)} have")
            what = (f"use --mode tags, or leave {'it' if len(blind) == 1 else 'them'} out with --cameras "
                    f"{','.join(seeing)}" if seeing else "use --mode tags")
            raise DatasetError(f"{p}: mode {config.mode!r} tracks features in every camera's images, but "
                               f"{which} only recorded tag detections, no images; {what}")

    decoded = tuple(c for c in cameras  # the cameras whose images the run decodes
                    if c in with_images and (detections[c] == "images" or config.mode != "tags"))
    check_first_images(p, source, rig, decoded, config.source.calibration, euroc)

    tag_map: TagMap | None = None
    tag_map_origin: str | None = None
    if config.source.tag_map is not None:
        tag_map = _read("tag map (--tag-map / source.tag_map)", read_tag_map, config.source.tag_map)
        tag_map_origin = str(config.source.tag_map)
    elif source.tag_map is not None:
        tag_map = source.tag_map
        side_car = p.with_name(p.name + ".calibration")
        candidates = (p / "tags.yaml", p / "mav0" / "tags.yaml", side_car / "tags.yaml")
        tag_map_origin = str(next((c for c in candidates if c.is_file()), f"the tag map of {p}"))
    est_cfg = config.estimator_for(cameras)
    if tag_map is None and not est_cfg.estimate_unknown_tags:
        raise ConfigError(f"{config.origin if config.origin != '<defaults>' else 'run configuration'}: "
                          f"estimator.estimate_unknown_tags is false, so every tag must be "
                          f"known, but there is no tag map: give --tag-map tags.yaml (or put tags.yaml in "
                          f"the dataset folder {p})")
    # mode vo with an IMU starts without tags (the IMU gives the scale): no tag map or size needed
    vo_without_tags = config.mode == "vo" and rig.imu is not None and est_cfg.use_imu
    if tag_map is None and est_cfg.tag_size_m is None and not vo_without_tags:
        where = "the run configuration" if config.origin == "<defaults>" else config.origin
        raise ConfigError(f"{p}: no tag map (no --tag-map, no tags.yaml in the dataset folder) and no "
                          f"estimator.tag_size_m in {where}: the tags' size, hence the scale, is "
                          "unknown. Give --tag-map tags.yaml, or set estimator.tag_size_m (the black "
                          "square's edge in metres, in a --config file) to estimate the tags online"
                          + (", or run --mode vo (visual-inertial odometry, started without tags)"
                             if rig.imu is not None else ""))
    for opt in ("estimate_extrinsics", "extrinsics_unknown"):
        for cam in getattr(est_cfg, opt):
            if cam not in cameras:
                raise ConfigError(f"{config.origin}: estimator.{opt} names camera {cam!r}, which "
                                  f"this run does not use (cameras: {', '.join(cameras)})")
    stamp_cam = config.source.frame_time_camera
    if stamp_cam is not None and stamp_cam not in cameras:
        raise ConfigError(f"{config.origin}: source.frame_time_camera names camera {stamp_cam!r}, which "
                          f"this run does not use (cameras: {', '.join(cameras)}); name one of them, or "
                          "leave it null (frames take their earliest stamp)")
    if est_cfg.extrinsics_unknown and set(est_cfg.extrinsics_unknown) >= set(cameras):
        raise ConfigError(f"{config.origin}: estimator.extrinsics_unknown lists every camera of the run "
                          f"({', '.join(cameras)}): at least one needs a known pose on the body to find "
                          "the others' from; remove one from the list or add a camera with --cameras")
    if config.frontend.families is not None:
        check_families_key(config.frontend.families, config.origin)
        families = config.frontend.families
    elif tag_map is not None and len(tag_map):
        families = tag_map.families
    else:
        families = DEFAULT_FAMILIES
    if rig.imu is None and _has_imu_data(source):
        notes.append(f"{p} has IMU data but no IMU calibration (imu0/sensor.yaml, or --imu-calibration "
                     "imu.yaml): the run does not use the IMU")
    tail = source.imu_after_cameras(cameras) if isinstance(source, EurocDataset) else 0
    if tail:
        notes.append(f"{p}: {tail} IMU samples later than {IMU_TAIL_S:g} s after the last camera record "
                     "are not read (nothing would use them)")
    recorded_families = _recorded_families(source, detections, tag_map, config)
    use_imu = rig.imu is not None and est_cfg.use_imu
    if not use_imu and est_cfg.use_imu:
        est_cfg = replace(est_cfg, use_imu=False)
    return RunSetup(path=p, source=source, rig=rig, tag_map=tag_map, tag_map_origin=tag_map_origin,
                    cameras=cameras, detections=detections, families=tuple(families), estimator=est_cfg,
                    use_imu=use_imu, config=config, notes=tuple(notes),
                    image_clock=_image_clock(source, detections), odometry=_odometry(source, config),
                    recorded_families=recorded_families)


def _recorded_families(source: Source, detections: Mapping[str, str], tag_map: TagMap | None,
                       config: RunConfig) -> dict[str, int]:
    """The family names the recorded detections give (a bag: its first messages per topic), each
    resolved once by the family rule here, so that a name without an answer stops the run before
    anything is written."""
    cams = [c for c, how in detections.items() if how == "file"]
    fn = getattr(source, "tag_family_names", None)
    if not cams or not callable(fn):
        return {}
    names: dict[str, int] = dict(fn(cams))
    rule = FamilyRule(tag_map, config.frontend.families, config.origin, names)
    for name in sorted(names):
        rule.resolve(name, f"{source.path}: recorded tag detections of {', '.join(sorted(cams))}")
    return names
