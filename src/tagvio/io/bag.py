"""ROS 1 and ROS 2 bags (sqlite3, mcap) through rosbags: topics, reading, writing.

The work is split over :mod:`tagvio.io.bag_topics` (what a bag holds, topic selection),
:mod:`tagvio.io.bag_reader` (:class:`BagSource`), :mod:`tagvio.io.bag_writer` (:class:`BagWriter`)
and :mod:`tagvio.io.bag_msgs` (message definitions and conversions, the AprilTag pixel rule).
"""

from __future__ import annotations

from tagvio.io.bag_reader import BagSource
from tagvio.io.bag_sidecar import calibration_dir
from tagvio.io.bag_topics import BagTopics, TopicInfo, bag_kind, list_topics
from tagvio.io.bag_writer import BagFormat, BagWriter

__all__ = ["BagFormat", "BagSource", "BagTopics", "BagWriter", "TopicInfo", "bag_kind", "calibration_dir",
           "list_topics"]
