"""The sections of the run configuration (``source``, ``frontend``, ``output``) on the schema.

Each section is a frozen dataclass whose fields are :func:`~tagvio.schema.setting`\\ s: type,
default, range and documentation in one place (docs/config.md is generated from them,
``tagvio config --docs``). :mod:`tagvio.pipeline.config` composes them into the
:class:`~tagvio.pipeline.config.RunConfig`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tagvio.errors import ConfigError
from tagvio.frontend.tag_config import TagDetectorConfig
from tagvio.frontend.tag_roi import RoiConfig
from tagvio.frontend.visual_config import VisualConfig
from tagvio.pipeline.source_rules import parse_pose7, rule_dumper, rule_parser
from tagvio.pipeline.tag_filter import IgnoreRule, RemapRule, TagFilter
from tagvio.schema import Context, parse, setting

__all__ = [
    "DETECTION_SOURCES",
    "RUN_MODES",
    "FrontendConfig",
    "OutputConfig",
    "SourceConfig",
    "TopicsConfig",
    "check_cameras",
    "check_mode",
    "parse_topics",
]

RUN_MODES: tuple[str, ...] = ("tags", "tags+vo", "vo")
"""``tags``: tag corners (+ IMU); ``tags+vo``: and map points of the visual frontend; ``vo``: map
points, with tags (or the IMU at rest without a tag map) only for the start (docs/vo.md)."""

DETECTION_SOURCES: tuple[str, ...] = ("auto", "file", "images")
"""``auto``: a camera's ``tag_detections.csv`` (or tag topic) where it has one, else detect in its
images; ``file``: recorded detections only (error for a camera without); ``images``: always detect."""


def check_mode(value: Any, source: str) -> str:
    if value not in RUN_MODES:
        raise ConfigError(f"{source}: mode {value!r} is not available in this version; "
                          f"accepted modes: {', '.join(RUN_MODES)}")
    return str(value)


def check_cameras(value: Any, source: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [v for v in value.split(",") if v.strip()]
    if not isinstance(value, list | tuple) or not value:
        raise ConfigError(f"{source}: cameras must be a non-empty list of names such as [cam0, cam1]")
    for v in value:
        if not isinstance(v, str) or not v.strip():
            raise ConfigError(f"{source}: 'cameras' must be a non-empty string, got {v!r}")
    names = tuple(v.strip() for v in value)
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: cameras lists a camera twice: {list(names)}")
    return names


def _ground_truth_topic(value: Any, ctx: Context, key: str) -> str | None:
    """None: chosen automatically; ``""``: none (a bag whose Odometry topic is not ground truth)."""
    if value is None or value == "":
        return value  # type: ignore[no-any-return]
    if not isinstance(value, str):
        raise ConfigError(f"{ctx.source}: {key!r} must be a non-empty string, got {value!r}")
    return value


@dataclass(frozen=True)
class TopicsConfig:
    """Bag topics. ``images``/``tags`` map camera names to topics; empty means auto-detect.
    ``ground_truth``: None chooses automatically, ``""`` means none.
    ``odometry``: a nav_msgs/Odometry topic of the body (relative-pose measurements between the
    estimator's states); None: none (never chosen automatically)."""

    imu: str | None = setting(None, "the IMU topic (sensor_msgs/Imu); null: chosen automatically")
    images: Mapping[str, str] = setting(default_factory=dict, kind="mapping camera: topic", doc=
        "image topics per camera; empty: chosen automatically (the camchain's `rostopic`, `tagvio inspect`)")
    tags: Mapping[str, str] = setting(default_factory=dict, kind="mapping camera: topic", doc=
        "AprilTag detection topics per camera")
    ground_truth: str | None = setting(None, parse=_ground_truth_topic, kind="topic, `\"\"` or null", doc=
        "the ground-truth topic; null: chosen automatically; `\"\"`: none (e.g. when the bag's only "
        "Odometry topic is not ground truth)")
    odometry: str | None = setting(None, kind="topic or null", doc=
        "a `nav_msgs/Odometry` topic of the body (its pose T_o_b in the odometry's own frame o; only "
        "relative motion is used): each frame takes the pose interpolated at its time (none outside the "
        "topic's span or in a hole over 0.5 s), and consecutive states get a relative-pose factor "
        "weighted by `estimator.odometry_sigma_rot_rad` / `odometry_sigma_pos_m` (ConFusion's process "
        "measurements, docs/estimator.md, \"Odometry\"). Without IMU a frame with odometry gets a state "
        "even without tags. Never chosen automatically, and left out of the automatic ground-truth "
        "choice. Counted as `odometry_factors` in `summary.json`'s `estimator_counts`.")
    origin: str = setting("source.topics", key=False, compare=False)  # "--topics" or "FILE: source.topics"

    @property
    def empty(self) -> bool:
        return (self.imu is None and not self.images and not self.tags and self.ground_truth is None
                and self.odometry is None)


def _topics(value: Any, ctx: Context, key: str) -> TopicsConfig:
    return replace(parse(TopicsConfig, value, ctx, key + "."), origin=f"{ctx.source}: source.topics")


def _tf_frames(value: Any, ctx: Context, key: str) -> tuple[str, str] | None:
    if value is None:
        return None
    if (not isinstance(value, list | tuple) or len(value) != 2
            or not all(isinstance(v, str) and v for v in value)):
        raise ConfigError(f"{ctx.source}: 'source.tf_frames' must be [parent, child] (two frame names of "
                          f"/tf, e.g. [world, vicon/body]), got {value!r}")
    return (value[0], value[1])


@dataclass(frozen=True)
class SourceConfig:
    """Where the data and its calibration come from, and the rules on its tag detections
    (:mod:`tagvio.pipeline.tag_filter`, parsed by :mod:`tagvio.pipeline.source_rules`)."""

    tag_map: Path | None = setting(None, shown_default="dataset `tags.yaml`", doc=
        "the tag map (`tags.yaml`, CONVENTIONS.md): poses T_m_t and sizes. The map frame is the world "
        "frame of the run.")
    calibration: Path | None = setting(None, shown_default="dataset `sensor.yaml` files",
                                       doc=
        "a Kalibr `camchain.yaml` (T_cam_imu, intrinsics, distortion, `timeshift_cam_imu`). It replaces "
        "the dataset's camera calibration; the camera folders then need no `sensor.yaml`.")
    imu_calibration: Path | None = setting(None, shown_default="dataset `imu0/sensor.yaml`",
                                           doc=
        "a Kalibr `imu.yaml` (noise densities and random walks).")
    topics: TopicsConfig = setting(default_factory=TopicsConfig, parse=_topics, doc=
        "bag topics: `imu`, `images` (camera -> topic), `tags` (camera -> AprilTag detection topic), "
        "`ground_truth` (`\"\"`: none, e.g. when the bag's only Odometry topic is not ground truth), "
        "`odometry`. Unknown keys are rejected. Ignored, with a note in `summary.json`, on a dataset "
        "folder (`odometry` there is an error).")
    sync_tolerance_ms: float = setting(1.0, lo=0.0, hi=1000.0, doc=
        "camera records whose times (on the IMU clock) differ by at most this form one frame; the frame "
        "takes the earliest stamp (or `frame_time_camera`'s).")
    frame_time_camera: str | None = setting(None, kind="camera name or null", doc=
        "a camera whose stamp a frame takes where that camera is in it (else the earliest stamp): "
        "TagSLAM's frames take their first camera's stamp, and so do its odometry factors. null: the "
        "earliest stamp.")
    on_disorder: str = setting("error", choices=("error", "sort", "drop"), doc=
        "samples out of time order or with a repeated timestamp in a CSV file (IMU, image list, tag "
        "detections, ground truth) or on a bag topic. `error`: the run stops with the file and line "
        "(topic and message) of the first one. `sort`: sorted by time, the first of equal timestamps "
        "kept. `drop`: every sample that goes back in time is dropped. What was sorted or dropped is in "
        "`summary.json`'s notes and counted (`skips.samples_out_of_order`).")
    max_gyro_rad_s: float = setting(100.0, lo=1e-3, hi=1e6, doc=
        "the largest angular rate (per axis) an IMU sample may have. Beyond it a sample is physically "
        "impossible (a corrupted file or message, not motion: MEMS gyros saturate below 40 rad/s).")
    max_accel_m_s2: float = setting(1000.0, lo=1e-3, hi=1e7, doc=
        "the largest specific force (per axis, about 100 g) an IMU sample may have.")
    on_invalid_imu: str = setting("error", choices=("error", "drop"), doc=
        "IMU samples that are NaN, infinite or beyond `max_gyro_rad_s` / `max_accel_m_s2`. `error`: the "
        "run stops naming the file and line (bags: topic, message and stamp) and the value. `drop`: they "
        "are dropped and counted (`summary.json` `skips.imu_samples_invalid`); the preintegration spans "
        "the gap they leave (up to `estimator.max_imu_gap_s`).")
    time_source: str = setting("header", choices=("header", "receive"), doc=
        "bags: a message's time is its `header.stamp`, or the time the bag recorded it (`receive`; for "
        "drivers that stamp badly).")
    reorder_window_s: float = setting(0.5, lo=0.0, hi=60.0, doc=
        "bags: messages are put in stamp order through a buffer of this span; a message whose stamp lags "
        "its place in the bag by more is an error (or dropped with `on_disorder: drop`).")
    tf_frames: tuple[str, str] | None = setting(None, parse=_tf_frames, kind="`[parent, child]`",
                                                doc=
        "bags: ground truth is the transform parent -> child of `/tf` (or of `topics.ground_truth`), e.g. "
        "`[world, vicon/body]`.")
    tag_pixel_offset: float | None = setting(None, lo=-2.0, hi=2.0, doc=
        "bags: px added to every corner of the AprilTag messages; null: by the detector the message names "
        "(`mit`: 0, any other: -0.5, the AprilTag 3 library's convention; "
        "[frontend.md](frontend.md#recorded-detections-family-names-corner-order-and-pixels)). Ignored, "
        "with a note, on a dataset folder.")
    ignore_tags: tuple[IgnoreRule, ...] = setting((), parse=rule_parser("ignore_tags"), kind="list",
                                                  dump=rule_dumper("ignore_tags"), doc=
        "detections dropped: a tag id (always, every camera), or `{ids: [..], camera: cam1, start_ns: .., "
        "end_ns: ..}` (`camera`, `start_ns`, `end_ns` optional; times compare with each camera message's "
        "stamp, IMU clock, integer ns).")
    tag_id_remap: tuple[RemapRule, ...] = setting((), parse=rule_parser("tag_id_remap"), kind="list",
                                                  dump=rule_dumper("tag_id_remap"), doc=
        "`{id: 5, to: 105, camera: cam0, start_ns: .., end_ns: ..}`: a detection of `id` is tag `to` "
        "while its stamp lies in the window (`camera`, `start_ns`, `end_ns` optional): a tag id used "
        "twice in one recording. Applied after `ignore_tags`, before `tag_ids`.")
    tag_ids: tuple[int, ...] | None = setting(None, parse=rule_parser("tag_ids"), kind="list of ids",
                                              shown_default="null (all)", dump=rule_dumper("tag_ids"),
                                              doc=
        "only detections of these ids (after `tag_id_remap`) are used. Counts of what each rule dropped "
        "or changed are in `summary.json`'s notes.")
    odometry_frame: tuple[float, ...] | None = setting(None, parse=rule_parser("odometry_frame"),
                                                       kind="`{position, quat_xyzw}`",
                                                       shown_default="null (identity)",
                                                       dump=rule_dumper("odometry_frame"),
                                                       doc=
        "T_body_odom: the pose of the frame `topics.odometry` reports in the body frame (TagSLAM's "
        "`T_body_odom`); its poses become the body's, `T_o_odom T_body_odom^-1`, so a relative motion is "
        "`T_body_odom dT_odom T_body_odom^-1`.")

    def tag_filter(self) -> TagFilter:
        """The detection rules of this source (a new filter with its own counts)."""
        return TagFilter(ignore=self.ignore_tags, remap=self.tag_id_remap, keep_ids=self.tag_ids)


def _families(value: Any, ctx: Context, key: str) -> tuple[str, ...] | None:
    if value is None:
        return None
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{ctx.source}: 'frontend.families' must be a list such as [tag36h11], "
                          f"got {value!r}")
    for f in value:
        if not isinstance(f, str) or not f:
            raise ConfigError(f"{ctx.source}: 'frontend.families' must be a non-empty string, got {f!r}")
    return tuple(value)


@dataclass(frozen=True)
class FrontendConfig:
    """The frontend: where tag detections come from, the AprilTag detector and its search, the
    visual frontend of the visual odometry modes, and where the measuring side runs.

    ``threaded``: where some camera's tags are detected in its images, read, decode and detect
    beside the estimator, in a process of its own (``matching: process``) or in a thread
    (``matching: thread``); same results as ``threaded: false`` (in sequence) in ``tags`` mode.
    Visual odometry modes: ``threaded`` runs the whole matching side (reading, decoding, tag
    detection, visual frontend) beside the estimator, in a process (deterministic, with the
    estimator's feedback ``feedback_lag`` frames old) or in a thread (docs/vo.md)."""

    detections: str = setting("auto", choices=DETECTION_SOURCES, doc=
        "where tag detections come from. `auto`: a camera's recorded detections "
        "(`mav0/camN/tag_detections.csv`, or a tag topic of a bag) where it has them, else AprilTag "
        "detection in its images. `file`: recorded detections only; a camera without them is an error. "
        "`images`: always detect in the images, ignoring recorded detections.")
    families: tuple[str, ...] | None = setting(None, parse=_families, kind="list",
                                               shown_default="tag map's families, else `[tag36h11]`",
                                               doc=
        "the AprilTag families to detect, spelled as the AprilTag 3 library spells them (`tag36h11`, "
        "`tag25h9`, ...).")
    quad_decimate: float = setting(1.0, lo=1.0, hi=8.0, doc=
        "AprilTag 3's `quad_decimate`: quads are found on the image decimated by this, corners still "
        "refined at full resolution. On whole 752x480 images 2 is 2.5-3.5x faster than 1 but misses small "
        "tags (the simulator's `default`: 96 % of the tags found instead of 100 %, corner error 95th "
        "percentile 0.24 instead of 0.16 px; `python benchmarks/tag_detection_bench.py`).")
    tag_full_frame_interval: int = setting(10, lo=1, doc=
        "tags are searched only in regions around the previous frame's tags, the whole image every this "
        "many frames and whenever a region could miss one (first frame, a frame without tags, a time gap, "
        "a detection at a region's edge, fast motion, most tags lost or new, regions over half the "
        "image); corners equal those of the whole-image search. A tag coming into view can be found up to "
        "this many frames late (on the simulator's `default`: 1 % of the detections). `1`: the whole "
        "image every frame (docs/frontend.md).")
    threaded: bool = setting(True, doc=
        "where tags are detected in images, reading, decoding and detection run beside the estimator "
        "(where `matching` says) and hand the measurements to it in order, so that they overlap with the "
        "estimator. In `tags` mode the estimator gets exactly the same measurements in the same order: "
        "results are identical with `false` (tested). In the visual odometry modes `threaded` runs the "
        "whole matching side (reading, decoding, tags, visual frontend) beside the estimator; `false` "
        "runs it in sequence (deterministic).")
    matching: str = setting("process", choices=("process", "thread"), doc=
        "with `threaded`: `process` runs the measuring side (in the visual odometry modes with the map) "
        "in a process of its own, on the other core (gtsam's optimizer and the tag factor hold the GIL, "
        "so a thread overlaps little); deterministic, identical output run after run (docs/vo.md). "
        "`thread`: in a thread of this process (in the visual odometry modes results then depend on "
        "timing). A process costs about a second to start (its own interpreter).")
    feedback_lag: int = setting(1, lo=0, doc=
        "with `matching: process`: frame k+1 is matched with the estimator's refined poses and map writes "
        "of frame k-`feedback_lag` and earlier, so that matching frame k+1 overlaps tracking frame k. "
        "`0`: no overlap, output identical to `threaded: false`.")
    tag_detector: TagDetectorConfig = setting(default_factory=TagDetectorConfig, doc=
        "the AprilTag 3 detector's options and the filters on its detections "
        "(`tagvio.frontend.tags.TagDetector`; rejections are counted in `summary.json`'s "
        "`skips.detector_rejected_*`).")
    roi: RoiConfig = setting(default_factory=RoiConfig, doc=
        "the search of tags in regions around the previous frame's tags (docs/frontend.md); the "
        "whole-image interval is `frontend.tag_full_frame_interval`.")
    visual: VisualConfig = setting(default_factory=VisualConfig, doc=
        "the visual frontend of `tags+vo` and `vo` (docs/frontend.md, docs/vo.md): tracking, "
        "outlier rejection, keyframes and new map points, per camera.")

    def detector_kwargs(self, families: Sequence[str]) -> dict[str, Any]:
        """:class:`~tagvio.frontend.tags.TagDetector`'s keyword arguments for ``families``."""
        return {"families": tuple(families), "quad_decimate": self.quad_decimate,
                "roi": replace(self.roi, full_frame_interval=self.tag_full_frame_interval),
                **self.tag_detector.kwargs()}


@dataclass(frozen=True)
class OutputConfig:
    """How often the run's static outputs are rewritten, and what else is computed for them."""

    static_every_frames: int = setting(60, lo=1, doc=
        "`calibration.yaml`, `tags_estimated.yaml` and a `summary.json` with `status: running` are "
        "rewritten (atomically) every this many frames, and at the end (also after a failure or Ctrl-C). "
        "One rewrite costs about 25 ms on the simulator's 26-tag scene (13 ms the two YAML files): 0.4 ms "
        "a frame at 60, 1.3 ms at 20. Trajectories, `states.csv` and `timing.csv` are flushed line by "
        "line.")
    covariance: bool = setting(False, doc=
        "ask the estimator for the newest state's covariance at every frame (about 2 ms per frame here) "
        "and put the NEES of the online poses against ground truth into `summary.json` (`nees_online`: "
        "mean over the poses of the 6-DoF, rotation and position NEES, with the 95 % bounds of a "
        "consistent estimator).")
    invert_trajectory: tuple[float, ...] | None = setting(
        None,
        parse=lambda value, ctx, key: parse_pose7(value, ctx.source, key),
        dump=rule_dumper("odometry_frame"),
        kind="`{position, quat_xyzw}`",
        shown_default="null (off)",
        doc="T_f_b, a fixed pose of the body (the camera rig) in a frame f: `trajectory.tum` and "
        "`trajectory_online.tum` then hold T_f_w(t) = T_f_b inv(T_w_b(t)), the pose of the world in f. For "
        "static cameras watching a moving tagged body, where the body's tags are the tag map (the world) and "
        "the rig moves in it: the files hold the body's trajectory in the cameras' frame f. `states.csv` "
        "(and `covariance_online.csv`) keep T_w_b, `tags_estimated.yaml` stays in w (so a viewer of the run "
        "folder shows the trajectory and the tags in different frames). `tagvio import tagslam` writes it "
        "for TagSLAM's static-camera setups ([tagslam.md](tagslam.md)).")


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

