"""Images in bags: lazy decoding checked against the calibration, and a topic's first image format.

An image topic whose pixels contradict the camera's calibration (another size, an encoding the
camera model cannot use) must not run as if it fitted: :func:`first_image_format` tells what a topic
holds from one message (the run checks it before it starts) and :func:`lazy_image` refuses a frame
whose size differs from the calibration (the run counts it as unreadable and goes on).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import BagError
from tagvio.io.bag_msgs import IMAGE_COMPRESSED, decode_image, stamp_ns
from tagvio.io.bag_topics import open_reader

__all__ = ["ImageFormat", "first_image_format", "lazy_image"]


@dataclass(frozen=True)
class ImageFormat:
    """What an image topic's first message holds: ``encoding`` (``compressed <format>`` for
    compressed images) and the size in pixels (None for a compressed image that does not decode)."""

    topic: str
    t_ns: int
    encoding: str
    width: int | None
    height: int | None


def lazy_image(raw: bytes, msgtype: str, store: Any, ros2: bool, where: str,
                calibrated: tuple[str, int, int] | None) -> Callable[[], NDArray[np.uint8]]:
    """A function decoding one serialized image message as grayscale uint8; with ``calibrated``
    ``(camera, width, height)`` an image of another size raises a :class:`BagError` naming both."""

    def decode() -> NDArray[np.uint8]:
        from rosbags.serde import SerdeError

        try:
            msg = store.deserialize_cdr(raw, msgtype) if ros2 else store.deserialize_ros1(raw, msgtype)
        except (SerdeError, ValueError, IndexError, struct.error, MemoryError) as exc:
            raise BagError(f"{where}: the image message cannot be deserialized ({type(exc).__name__}: "
                           f"{exc}); the bag may be corrupt") from None
        img = decode_image(msg, msgtype, where)
        if calibrated is not None and (img.shape[1], img.shape[0]) != calibrated[1:]:
            cam, w, h = calibrated
            raise BagError(f"{where}: image is {img.shape[1]}x{img.shape[0]} but the calibration of {cam} "
                           f"says {w}x{h}; frame skipped")
        return img

    return decode



def first_image_format(path: str | Path, topic: str) -> ImageFormat | None:
    """What the first message on an image ``topic`` holds (None without one): the message's
    encoding and size (raw images) or the decoded pixels' size (compressed images; None when the
    first image does not decode). One message is read, whatever the bag's length."""
    with open_reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        ros2 = bool(reader.is2)
        store = reader.typestore
        for conn, _, raw in reader.messages(connections=conns):
            deser = store.deserialize_cdr if ros2 else store.deserialize_ros1
            msg = deser(raw, conn.msgtype)
            t = stamp_ns(msg.header.stamp)
            if conn.msgtype == IMAGE_COMPRESSED:
                try:
                    img = decode_image(msg, conn.msgtype, topic)
                except BagError:
                    return ImageFormat(topic, t, f"compressed {msg.format}", None, None)
                return ImageFormat(topic, t, f"compressed {msg.format}", int(img.shape[1]), int(img.shape[0]))
            return ImageFormat(topic, t, str(msg.encoding), int(msg.width), int(msg.height))
    return None
