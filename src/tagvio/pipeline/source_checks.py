"""Checks of a recording against its calibration and the run's topic choices, before a run starts.

What contradicts the calibration must not run as if it fitted (a 640x400 bag under a 752x480
calibration ran to the end with a reprojection RMS of 5.2 px instead of 0.08): each check here
raises a :class:`~tagvio.errors.TagvioError` naming the topic or file and both values, and says
which command-line option or configuration key fixes it. Frames that differ later in a recording are
skipped and counted by the readers (``images_unreadable``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tagvio.errors import CalibrationError, ConfigError, DatasetError, TagvioError
from tagvio.io.calibration import SensorRig
from tagvio.io.yamlio import load_yaml

__all__ = ["calibration_origin", "check_first_images", "check_topic_keys", "check_topics_match_calibration"]


def calibration_origin(path: Path, camera: str, override: Path | None, euroc: bool) -> str:
    """Where the calibration of ``camera`` came from, for messages."""
    if override is not None:
        return f"{override} (--calibration)"
    if euroc:
        from tagvio.io.euroc import find_mav0

        return str(find_mav0(path) / camera / "sensor.yaml")
    return str(path.with_name(path.name + ".calibration") / "camchain.yaml")


def check_topic_keys(topics: Any, calibrated: tuple[str, ...]) -> None:
    """Every camera named in ``--topics`` / ``source.topics`` (a :class:`TopicsConfig`) must be a
    calibrated camera, and no two cameras may read one image topic."""
    where = topics.origin
    for kind, mapping in (("", topics.images), (".tags", topics.tags)):
        for key, topic in mapping.items():
            if key not in calibrated:
                free = [c for c in calibrated if c not in mapping]
                hint = f"; write {free[0]}{kind}={topic}" if len(free) == 1 else ""
                raise ConfigError(f"{where}: {key}{kind}={topic} names camera {key!r}, which has no "
                                  f"calibration (calibrated cameras: {', '.join(calibrated)}){hint}")
        by_topic: dict[str, str] = {}
        for key, topic in sorted(mapping.items()):
            if topic in by_topic:
                raise ConfigError(f"{where}: cameras {by_topic[topic]!r} and {key!r} both read {topic}; "
                                  "each camera has its own topic")
            by_topic[topic] = key


def _rostopics(camchain: Path) -> dict[str, str]:
    """Kalibr's ``rostopic`` of each camera of a camchain (empty when the file has none)."""
    try:
        d = load_yaml(camchain)
    except TagvioError:
        return {}
    if not isinstance(d, Mapping):
        return {}
    return {str(k): str(v["rostopic"]) for k, v in d.items() if isinstance(v, Mapping) and v.get("rostopic")}


def check_topics_match_calibration(path: Path, images: Mapping[str, str], camchain: Path | None,
                                   topics_origin: str) -> None:
    """A camera's frames must not come from a topic its camchain gives to another camera (the frames
    of cam0 under the calibration of cam1: a silently wrong result)."""
    if camchain is None or not camchain.is_file():
        return
    ros = _rostopics(camchain)
    owner = {t: c for c, t in ros.items()}
    for cam, topic in images.items():
        other = owner.get(topic)
        if other is not None and other != cam:
            raise ConfigError(
                f"{topics_origin}: {cam} reads {topic}, but {camchain} calibrates {other} on {topic} "
                f"(rostopic){f' and {cam} on ' + ros[cam] if cam in ros else ''}: the images of {other} "
                f"would be used with the calibration of {cam}; write {cam}={ros.get(cam, 'TOPIC')} "
                f"(in --topics or source.topics)")


def check_first_images(path: Path, source: Any, rig: SensorRig, cameras: tuple[str, ...],
                       override: Path | None, euroc: bool) -> None:
    """The first image of each camera must have the calibrated size and, in a bag, an encoding
    tagvio reads; else an error naming the topic (or file), the camera and both values."""
    for cam in cameras:
        cal = rig.camera(cam).camera
        origin = calibration_origin(path, cam, override, euroc)
        fix = ("give the calibration of this camera at this resolution (--calibration camchain.yaml, "
               "or source.calibration), or the camera's own images")
        if euroc:
            _check_euroc(source, cam, cal.width, cal.height, origin, fix)
            continue
        first = getattr(source, "first_image", None)
        fmt = first(cam) if callable(first) else None
        if fmt is None:
            continue
        from tagvio.io.bag_msgs import IMAGE_ENCODINGS

        if not fmt.encoding.startswith("compressed ") and fmt.encoding not in IMAGE_ENCODINGS:
            raise DatasetError(
                f"{path}: topic {fmt.topic}: the images of {cam} are encoded {fmt.encoding!r}, which the "
                f"camera model cannot use (tagvio reads {', '.join(IMAGE_ENCODINGS)} and compressed "
                f"images); record the camera's raw or compressed image topic and give it with "
                f"--topics {cam}=TOPIC")
        if fmt.width is not None and (fmt.width, fmt.height) != (cal.width, cal.height):
            raise CalibrationError(
                f"{path}: topic {fmt.topic}: the images of {cam} are {fmt.width}x{fmt.height} (first "
                f"message, t = {fmt.t_ns} ns) but its calibration {origin} says "
                f"{cal.width}x{cal.height}; {fix} (--topics {cam}=TOPIC)")


def _check_euroc(source: Any, cam: str, width: int, height: int, origin: str, fix: str) -> None:
    images = getattr(source, "images", None)
    if not callable(images):
        return
    msg = next(iter(images(cam)), None)
    if msg is None or not msg.source:
        return
    from tagvio.io.euroc import read_image

    try:
        img = read_image(msg.source)
    except DatasetError:
        return  # an unreadable first file is skipped and counted like any other
    if (img.shape[1], img.shape[0]) != (width, height):
        raise CalibrationError(f"{msg.source}: the images of {cam} are {img.shape[1]}x{img.shape[0]} but its "
                               f"calibration {origin} says {width}x{height}; {fix} (mav0/{cam}/data)")
