"""The run configuration: one YAML file, validated, composed of one section per component.

A run configuration (``tagvio run --config FILE``) has these top-level keys, each optional::

    mode: tags                 # which measurements drive the estimator; see RUN_MODES
    cameras: [cam0, cam1]      # cameras to use (default: every calibrated camera of the source)
    full_batch: false          # solve all states at once instead of the moving horizon
    source: {...}              # SourceConfig: calibration files, tag map, bag topics, stereo sync
    frontend: {...}            # FrontendConfig: where tag detections come from, detector options
    estimator: {...}           # the estimator's EstimatorConfig (validated by the estimator)
    evaluation: {...}          # EvaluationConfig: how ATE against ground truth is computed
    output: {...}              # OutputConfig: how often the static parameters are rewritten

``docs/config.md`` is the reference with an example. Unknown keys, wrong types and out-of-range
values raise :class:`~tagvio.errors.ConfigError` naming the file and the dotted key. Relative paths
in a file are resolved against the file's folder. There are no global parameter objects: a
:class:`RunConfig` is built once and passed down.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.io.yamlio import load_yaml
from tagvio.pipeline.source_rules import RULE_KEYS, parse_source_rules, source_rules_dict
from tagvio.pipeline.tag_filter import IgnoreRule, RemapRule, TagFilter

__all__ = [
    "DETECTION_SOURCES",
    "RUN_MODES",
    "EvaluationConfig",
    "FrontendConfig",
    "OutputConfig",
    "RunConfig",
    "SourceConfig",
    "TopicsConfig",
    "load_run_config",
    "parse_topics",
    "wants_matching_process",
]

RUN_MODES: tuple[str, ...] = ("tags", "tags+vo", "vo")
"""``tags``: tag corners (+ IMU); ``tags+vo``: and map points of the visual frontend; ``vo``: map
points, with tags (or the IMU at rest without a tag map) only for the start (docs/vo.md)."""

DETECTION_SOURCES: tuple[str, ...] = ("auto", "file", "images")
"""``auto``: a camera's ``tag_detections.csv`` (or tag topic) where it has one, else detect in its
images; ``file``: recorded detections only (error for a camera without); ``images``: always detect."""

ALIGNMENTS: tuple[str, ...] = ("se3", "sim3", "posyaw", "none")


@dataclass(frozen=True)
class TopicsConfig:
    """Bag topics. ``images``/``tags`` map camera names to topics; empty means auto-detect.
    ``ground_truth``: None chooses automatically, ``""`` means none.
    ``odometry``: a nav_msgs/Odometry topic of the body (relative-pose measurements between the
    estimator's states); None: none (never chosen automatically)."""

    imu: str | None = None
    images: Mapping[str, str] = field(default_factory=dict)
    tags: Mapping[str, str] = field(default_factory=dict)
    ground_truth: str | None = None
    odometry: str | None = None
    origin: str = field(default="source.topics", compare=False)  # "--topics" or "FILE: source.topics"

    @property
    def empty(self) -> bool:
        return (self.imu is None and not self.images and not self.tags and self.ground_truth is None
                and self.odometry is None)


@dataclass(frozen=True)
class SourceConfig:
    """Where the data and its calibration come from.

    ``calibration`` (Kalibr camchain) and ``imu_calibration`` (Kalibr imu.yaml) replace the
    calibration a dataset folder carries (its ``sensor.yaml`` files); a bag needs them.
    ``sync_tolerance_ms``: images of different cameras closer than this in time form one frame
    (a stereo pair); the frame takes the earliest stamp.
    ``on_disorder``: samples out of time order (or repeated stamps) in a file or topic are an error
    (``error``), sorted (``sort``: the first of equal stamps kept) or dropped (``drop``).
    ``max_gyro_rad_s``, ``max_accel_m_s2``: IMU samples beyond these (per axis), or not finite, are
    physically impossible: an error naming the line or message (``on_invalid_imu: error``) or dropped
    and counted (``drop``). Bags: ``time_source`` (``header`` stamps or the bag's ``receive``
    times), ``reorder_window_s`` (how far a message's stamp may lag its place in the bag),
    ``tf_frames`` (``[parent, child]``: ground truth from that transform of ``/tf``).
    ``tag_pixel_offset`` (px): added to the corners of a bag's AprilTag messages; None: by the
    detector the message names (0 for ``mit``, -0.5 for the AprilTag 3 library's convention;
    docs/frontend.md).
    Rules on tag detections (:mod:`tagvio.pipeline.tag_filter`): ``ignore_tags`` (ids dropped,
    always or per camera and time window), ``tag_id_remap`` (an id that stands for another tag
    during given times), ``tag_ids`` (only these ids are used). ``odometry_frame``: (x, y, z, qx,
    qy, qz, qw) of T_body_odom, the pose of the odometry's frame in the body frame (TagSLAM's
    ``T_body_odom``; None: identity).
    """

    tag_map: Path | None = None
    calibration: Path | None = None
    imu_calibration: Path | None = None
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    sync_tolerance_ms: float = 1.0
    on_disorder: str = "error"
    max_gyro_rad_s: float = 100.0
    max_accel_m_s2: float = 1000.0
    on_invalid_imu: str = "error"
    time_source: str = "header"
    reorder_window_s: float = 0.5
    tf_frames: tuple[str, str] | None = None
    tag_pixel_offset: float | None = None
    ignore_tags: tuple[IgnoreRule, ...] = ()
    tag_id_remap: tuple[RemapRule, ...] = ()
    tag_ids: tuple[int, ...] | None = None
    odometry_frame: tuple[float, ...] | None = None

    def tag_filter(self) -> TagFilter:
        """The detection rules of this source (a new filter with its own counts)."""
        return TagFilter(ignore=self.ignore_tags, remap=self.tag_id_remap, keep_ids=self.tag_ids)


@dataclass(frozen=True)
class FrontendConfig:
    """Tag detection. ``families`` None: the tag map's families, else ``("tag36h11",)``.
    ``tag_full_frame_interval``: tags are searched around the previous frame's tags, the whole
    image every this many frames and whenever a region could miss one (1: every frame the whole
    image; :mod:`tagvio.frontend.tag_roi`).
    ``threaded``: where some camera's tags are detected in its images, read, decode and detect
    beside the estimator, in a process of its own (``matching: process``) or in a thread
    (``matching: thread``); same results as ``threaded: false`` (in sequence) in ``tags`` mode.
    Visual odometry modes: ``threaded`` runs the whole matching side (reading, decoding, tag
    detection, visual frontend) beside the estimator, in a process (deterministic, with the
    estimator's feedback ``feedback_lag`` frames old) or in a thread (docs/vo.md)."""

    detections: str = "auto"
    families: tuple[str, ...] | None = None
    quad_decimate: float = 1.0
    tag_full_frame_interval: int = 10
    threaded: bool = True
    matching: str = "process"
    feedback_lag: int = 1


@dataclass(frozen=True)
class EvaluationConfig:
    """ATE against ground truth (where the data has it): alignment and association tolerance."""

    align: str = "se3"
    max_diff_ms: float = 10.0


@dataclass(frozen=True)
class OutputConfig:
    """``static_every_frames``: rewrite calibration.yaml, tags_estimated.yaml and summary.json
    every this many frames during the run (always at the end; a rewrite cost 25 ms on the
    simulator's 26-tag scene, 1.3 ms a frame at every 20th: 60 is 3 s at 20 Hz).
    ``covariance``: ask the estimator for the newest state's covariance at every frame, for the
    NEES of the online estimate against ground truth in summary.json (costs a marginal
    covariance per frame)."""

    static_every_frames: int = 60
    covariance: bool = False


@dataclass(frozen=True)
class RunConfig:
    """Everything ``tagvio run`` needs besides the input path and the output folder.

    ``estimate_all_extrinsics``: estimate T_b_c of every camera used (``--estimate-extrinsics``,
    or ``estimator.estimate_extrinsics: all``); resolved by :meth:`estimator_for`.
    """

    mode: str = "tags"
    cameras: tuple[str, ...] | None = None
    full_batch: bool = False
    source: SourceConfig = field(default_factory=SourceConfig)
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    estimate_all_extrinsics: bool = False
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    origin: str = field(default="<defaults>", compare=False)  # the file it came from, for messages

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, source: str = "<config>",
                  base_dir: Path | None = None) -> RunConfig:
        """Validate a parsed YAML mapping; ``source`` names the file in error messages."""
        return _parse_run(d if d is not None else {}, source, base_dir)

    def with_overrides(
        self,
        *,
        mode: str | None = None,
        cameras: Sequence[str] | None = None,
        batch_size: int | None = None,
        estimate_extrinsics: bool | None = None,
        full_batch: bool | None = None,
        tag_map: Path | None = None,
        calibration: Path | None = None,
        imu_calibration: Path | None = None,
        topics: TopicsConfig | None = None,
    ) -> RunConfig:
        """The configuration with command-line options applied on top (None: keep the file's)."""
        cfg = self
        if mode is not None:
            cfg = replace(cfg, mode=_check_mode(mode, "--mode"))
        if cameras is not None:
            cfg = replace(cfg, cameras=_check_cameras(list(cameras), "--cameras"))
        if batch_size is not None:
            cfg = replace(cfg, estimator=_estimator_from_dict(
                {**_estimator_fields(cfg.estimator), "batch_size": batch_size}, "--batch-size"))
        if estimate_extrinsics:
            cfg = replace(cfg, estimate_all_extrinsics=True,
                          estimator=replace(cfg.estimator, estimate_extrinsics=()))
        if full_batch is not None:
            cfg = replace(cfg, full_batch=bool(full_batch))
        src = cfg.source
        if tag_map is not None:
            src = replace(src, tag_map=Path(tag_map))
        if calibration is not None:
            src = replace(src, calibration=Path(calibration))
        if imu_calibration is not None:
            src = replace(src, imu_calibration=Path(imu_calibration))
        if topics is not None and not topics.empty:
            src = replace(src, topics=topics)
        return replace(cfg, source=src)

    def estimator_for(self, camera_names: Sequence[str]) -> EstimatorConfig:
        """The estimator configuration for a run on ``camera_names`` (resolves "all extrinsics")."""
        if not self.estimate_all_extrinsics:
            return self.estimator
        return replace(self.estimator, estimate_extrinsics=tuple(camera_names))

    def to_dict(self) -> dict[str, Any]:
        """A plain mapping (YAML/JSON-ready) that :meth:`from_dict` reads back to an equal config."""
        est = _jsonable(_estimator_fields(self.estimator))
        if self.estimate_all_extrinsics:
            est["estimate_extrinsics"] = "all"
        t = self.source.topics
        return {
            "mode": self.mode,
            "cameras": list(self.cameras) if self.cameras is not None else None,
            "full_batch": self.full_batch,
            "source": {
                "tag_map": _path_str(self.source.tag_map),
                "calibration": _path_str(self.source.calibration),
                "imu_calibration": _path_str(self.source.imu_calibration),
                "topics": {"imu": t.imu, "images": dict(t.images), "tags": dict(t.tags),
                           "ground_truth": t.ground_truth, "odometry": t.odometry},
                "sync_tolerance_ms": self.source.sync_tolerance_ms,
                "on_disorder": self.source.on_disorder,
                "max_gyro_rad_s": self.source.max_gyro_rad_s,
                "max_accel_m_s2": self.source.max_accel_m_s2,
                "on_invalid_imu": self.source.on_invalid_imu,
                "time_source": self.source.time_source,
                "reorder_window_s": self.source.reorder_window_s,
                "tf_frames": list(self.source.tf_frames) if self.source.tf_frames is not None else None,
                "tag_pixel_offset": self.source.tag_pixel_offset,
                **source_rules_dict(self.source),
            },
            "frontend": {
                "detections": self.frontend.detections,
                "families": list(self.frontend.families) if self.frontend.families is not None else None,
                "quad_decimate": self.frontend.quad_decimate,
                "tag_full_frame_interval": self.frontend.tag_full_frame_interval,
                "threaded": self.frontend.threaded,
                "matching": self.frontend.matching,
                "feedback_lag": self.frontend.feedback_lag,
            },
            "estimator": est,
            "evaluation": {"align": self.evaluation.align, "max_diff_ms": self.evaluation.max_diff_ms},
            "output": {"static_every_frames": self.output.static_every_frames,
                       "covariance": self.output.covariance},
        }


def wants_matching_process(config: RunConfig) -> bool:
    """Whether a run of ``config`` puts its matching side in a process of its own for certain
    (a visual odometry mode, threaded, ``matching: process``, not the full batch): a command may
    start that process ahead (:class:`~tagvio.pipeline.child.StartedChild`). ``tags``
    mode's process depends on the input (detections from images) and is started by the run."""
    fc = config.frontend
    return config.mode != "tags" and fc.threaded and fc.matching == "process" and not config.full_batch


def load_run_config(path: str | Path) -> RunConfig:
    """Read and validate a run configuration file (YAML)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: run configuration file not found")
    data = load_yaml(p, error=ConfigError)  # names file and line; rejects repeated keys
    if data is not None and not isinstance(data, Mapping):
        raise ConfigError(f"{p}: a run configuration is a mapping of keys, got {type(data).__name__}")
    return RunConfig.from_dict(data, source=str(p), base_dir=p.parent)


def parse_topics(items: Sequence[str], source: str = "--topics") -> TopicsConfig:
    """Parse ``KEY=TOPIC`` items: ``imu=/imu0``, ``ground_truth=/gt``, ``odometry=/odom``,
    ``cam0=/cam0/image_raw`` (an image topic), ``cam0.tags=/cam0/tags`` (a tag detection topic)."""
    imu: str | None = None
    gt: str | None = None
    odom: str | None = None
    images: dict[str, str] = {}
    tags: dict[str, str] = {}
    for item in items:
        key, sep, topic = item.partition("=")
        key, topic = key.strip(), topic.strip()
        if not sep or not key or not topic:
            raise ConfigError(f"{source}: {item!r} is not KEY=TOPIC (e.g. imu=/imu0, cam0=/cam0/image_raw, "
                              "cam0.tags=/cam0/tags, ground_truth=/vicon)")
        if key == "imu":
            imu = topic
        elif key == "ground_truth":
            gt = topic
        elif key == "odometry":
            odom = topic
        elif key.endswith(".tags"):
            tags[key.removesuffix(".tags")] = topic
        elif key.endswith(".images"):
            images[key.removesuffix(".images")] = topic
        else:
            images[key] = topic
    return TopicsConfig(imu=imu, images=images, tags=tags, ground_truth=gt, odometry=odom, origin=source)


# --- validation helpers -------------------------------------------------------------------------

_TOP_KEYS = ("mode", "cameras", "full_batch", "source", "frontend", "estimator", "evaluation", "output")


def _check_keys(d: Mapping[str, Any], known: Sequence[str], source: str, prefix: str) -> None:
    for key in d:
        if key not in known:
            name = f"{prefix}{key}"
            close = difflib.get_close_matches(str(key), list(known), n=1)
            hint = f"; did you mean {prefix + close[0]!r}?" if close else ""
            raise ConfigError(f"{source}: unknown key {name!r}{hint} (known keys under "
                              f"{prefix.rstrip('.') or 'the top level'}: {', '.join(known)})")


def _mapping(value: Any, source: str, key: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{source}: {key!r} must be a mapping, got {type(value).__name__} {value!r}")
    return value


def _bool(value: Any, source: str, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{source}: {key!r} must be true or false, got {value!r}")
    return value


def _finite(value: Any) -> bool:
    """A finite number, also for an integer too large for a float (YAML reads 1000...0 as an int)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _number(value: Any, source: str, key: str, lo: float, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not _finite(value):
        shown = value if not isinstance(value, int) else f"{str(value)[:20]}... ({len(str(value))} digits)"
        raise ConfigError(f"{source}: {key!r} must be a finite number, got {shown}")
    if not lo <= value <= hi:
        raise ConfigError(f"{source}: {key!r} = {value} is out of range [{lo}, {hi}]")
    return float(value)


def _int(value: Any, source: str, key: str, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{source}: {key!r} must be an integer, got {value!r}")
    if value < lo:
        raise ConfigError(f"{source}: {key!r} = {value} must be at least {lo}")
    return value


def _str(value: Any, source: str, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{source}: {key!r} must be a non-empty string, got {value!r}")
    return value


def _choice(value: Any, choices: Sequence[str], source: str, key: str) -> str:
    if value not in choices:
        raise ConfigError(f"{source}: {key!r} = {value!r} is not one of: {', '.join(choices)}")
    return str(value)


def _check_mode(value: Any, source: str) -> str:
    if value not in RUN_MODES:
        raise ConfigError(f"{source}: mode {value!r} is not available in this version; "
                          f"accepted modes: {', '.join(RUN_MODES)}")
    return str(value)


def _check_cameras(value: Any, source: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [v for v in value.split(",") if v.strip()]
    if not isinstance(value, list | tuple) or not value:
        raise ConfigError(f"{source}: cameras must be a non-empty list of names such as [cam0, cam1]")
    names = tuple(_str(v, source, "cameras").strip() for v in value)
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: cameras lists a camera twice: {list(names)}")
    return names


def _path(value: Any, source: str, key: str, base_dir: Path | None) -> Path | None:
    if value is None:
        return None
    p = Path(_str(value, source, key)).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    return p


def _topic_map(value: Any, source: str, key: str) -> dict[str, str]:
    m = _mapping(value, source, key)
    return {_str(k, source, key): _str(v, source, f"{key}.{k}") for k, v in m.items()}


def _parse_topics(value: Any, source: str) -> TopicsConfig:
    d = _mapping(value, source, "source.topics")
    _check_keys(d, ("imu", "images", "tags", "ground_truth", "odometry"), source, "source.topics.")
    return TopicsConfig(
        imu=_str(d["imu"], source, "source.topics.imu") if d.get("imu") is not None else None,
        images=_topic_map(d.get("images"), source, "source.topics.images"),
        tags=_topic_map(d.get("tags"), source, "source.topics.tags"),
        ground_truth=_ground_truth_topic(d.get("ground_truth"), source),
        odometry=(_str(d["odometry"], source, "source.topics.odometry")
                  if d.get("odometry") is not None else None),
        origin=f"{source}: source.topics",
    )


def _ground_truth_topic(value: Any, source: str) -> str | None:
    """None: chosen automatically; ``""``: none (a bag whose Odometry topic is not ground truth)."""
    if value is None or value == "":
        return value
    return _str(value, source, "source.topics.ground_truth")


_SOURCE_KEYS = ("tag_map", "calibration", "imu_calibration", "topics", "sync_tolerance_ms", "on_disorder",
                "max_gyro_rad_s", "max_accel_m_s2", "on_invalid_imu", "time_source", "reorder_window_s",
                "tf_frames", "tag_pixel_offset", *RULE_KEYS)


def _parse_source(value: Any, source: str, base_dir: Path | None) -> SourceConfig:
    d = _mapping(value, source, "source")
    _check_keys(d, _SOURCE_KEYS, source, "source.")
    dflt = SourceConfig()
    tf = d.get("tf_frames")
    tf_frames: tuple[str, str] | None = None
    if tf is not None:
        if not isinstance(tf, list | tuple) or len(tf) != 2:
            raise ConfigError(f"{source}: 'source.tf_frames' must be [parent, child] (two frame names of "
                              f"/tf, e.g. [world, vicon/body]), got {tf!r}")
        tf_frames = (_str(tf[0], source, "source.tf_frames[0]"), _str(tf[1], source, "source.tf_frames[1]"))
    return SourceConfig(
        tag_map=_path(d.get("tag_map"), source, "source.tag_map", base_dir),
        calibration=_path(d.get("calibration"), source, "source.calibration", base_dir),
        imu_calibration=_path(d.get("imu_calibration"), source, "source.imu_calibration", base_dir),
        topics=_parse_topics(d.get("topics"), source),
        sync_tolerance_ms=_number(d.get("sync_tolerance_ms", dflt.sync_tolerance_ms), source,
                                  "source.sync_tolerance_ms", 0.0, 1000.0),
        on_disorder=_choice(d.get("on_disorder", dflt.on_disorder), ("error", "sort", "drop"), source,
                            "source.on_disorder"),
        max_gyro_rad_s=_number(d.get("max_gyro_rad_s", dflt.max_gyro_rad_s), source, "source.max_gyro_rad_s",
                               1e-3, 1e6),
        max_accel_m_s2=_number(d.get("max_accel_m_s2", dflt.max_accel_m_s2), source, "source.max_accel_m_s2",
                               1e-3, 1e7),
        on_invalid_imu=_choice(d.get("on_invalid_imu", dflt.on_invalid_imu), ("error", "drop"), source,
                               "source.on_invalid_imu"),
        time_source=_choice(d.get("time_source", dflt.time_source), ("header", "receive"), source,
                            "source.time_source"),
        reorder_window_s=_number(d.get("reorder_window_s", dflt.reorder_window_s), source,
                                 "source.reorder_window_s", 0.0, 60.0),
        tf_frames=tf_frames,
        tag_pixel_offset=(None if d.get("tag_pixel_offset") is None else
                          _number(d["tag_pixel_offset"], source, "source.tag_pixel_offset", -2.0, 2.0)),
        **parse_source_rules(d, source),
    )


def _parse_frontend(value: Any, source: str) -> FrontendConfig:
    d = _mapping(value, source, "frontend")
    _check_keys(d, ("detections", "families", "quad_decimate", "tag_full_frame_interval", "threaded",
                    "matching", "feedback_lag"), source, "frontend.")
    dflt = FrontendConfig()
    fam = d.get("families")
    families: tuple[str, ...] | None = None
    if fam is not None:
        if isinstance(fam, str):
            fam = [fam]
        if not isinstance(fam, list) or not fam:
            raise ConfigError(f"{source}: 'frontend.families' must be a list such as [tag36h11], got {fam!r}")
        families = tuple(_str(f, source, "frontend.families") for f in fam)
    return FrontendConfig(
        detections=_choice(d.get("detections", dflt.detections), DETECTION_SOURCES, source,
                           "frontend.detections"),
        families=families,
        quad_decimate=_number(d.get("quad_decimate", dflt.quad_decimate), source, "frontend.quad_decimate",
                              1.0, 8.0),
        tag_full_frame_interval=_int(d.get("tag_full_frame_interval", dflt.tag_full_frame_interval), source,
                                     "frontend.tag_full_frame_interval", 1),
        threaded=_bool(d.get("threaded", dflt.threaded), source, "frontend.threaded"),
        matching=_choice(d.get("matching", dflt.matching), ("process", "thread"), source,
                         "frontend.matching"),
        feedback_lag=_int(d.get("feedback_lag", dflt.feedback_lag), source, "frontend.feedback_lag", 0),
    )


def _parse_evaluation(value: Any, source: str) -> EvaluationConfig:
    d = _mapping(value, source, "evaluation")
    _check_keys(d, ("align", "max_diff_ms"), source, "evaluation.")
    dflt = EvaluationConfig()
    return EvaluationConfig(
        align=_choice(d.get("align", dflt.align), ALIGNMENTS, source, "evaluation.align"),
        max_diff_ms=_number(d.get("max_diff_ms", dflt.max_diff_ms), source, "evaluation.max_diff_ms",
                            0.0, 10_000.0),
    )


def _parse_output(value: Any, source: str) -> OutputConfig:
    d = _mapping(value, source, "output")
    _check_keys(d, ("static_every_frames", "covariance"), source, "output.")
    dflt = OutputConfig()
    return OutputConfig(static_every_frames=_int(d.get("static_every_frames", dflt.static_every_frames),
                                                 source, "output.static_every_frames", 1),
                        covariance=_bool(d.get("covariance", dflt.covariance), source, "output.covariance"))


def _estimator_fields(cfg: EstimatorConfig) -> dict[str, Any]:
    return dict(cfg.to_dict())


def _estimator_from_dict(d: Mapping[str, Any], source: str) -> EstimatorConfig:
    try:
        return EstimatorConfig.from_dict(dict(d), source=source)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: invalid estimator setting: {exc}") from exc


def _parse_estimator(value: Any, source: str) -> tuple[EstimatorConfig, bool]:
    d = dict(_mapping(value, source, "estimator"))
    ext = d.get("estimate_extrinsics")
    all_ext = ext is True or ext == "all"
    if all_ext or ext is False:
        del d["estimate_extrinsics"]
    return _estimator_from_dict(d, source), all_ext


def _parse_run(d: Mapping[str, Any], source: str, base_dir: Path | None) -> RunConfig:
    if not isinstance(d, Mapping):
        raise ConfigError(f"{source}: a run configuration is a mapping of keys, got {type(d).__name__}")
    _check_keys(d, _TOP_KEYS, source, "")
    dflt = RunConfig()
    est, all_ext = _parse_estimator(d.get("estimator"), source)
    cams = d.get("cameras")
    return RunConfig(
        mode=_check_mode(d.get("mode", dflt.mode), source),
        cameras=_check_cameras(cams, source) if cams is not None else None,
        full_batch=_bool(d.get("full_batch", dflt.full_batch), source, "full_batch"),
        source=_parse_source(d.get("source"), source, base_dir),
        frontend=_parse_frontend(d.get("frontend"), source),
        estimator=est,
        estimate_all_extrinsics=all_ext,
        evaluation=_parse_evaluation(d.get("evaluation"), source),
        output=_parse_output(d.get("output"), source),
        origin=source,
    )


def _path_str(p: Path | None) -> str | None:
    return str(p) if p is not None else None


def _jsonable(value: Any) -> Any:
    """Tuples to lists, numpy scalars/arrays to Python, recursively (for YAML/JSON echoes)."""
    import numpy as np

    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
