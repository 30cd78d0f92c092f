"""Other tools' configurations as tagvio's files (rank 2: depends on io and geometry only).

- :mod:`tagvio.interop.tagslam`: ``tagvio import tagslam CONFIG_DIR --out DIR``: TagSLAM's
  ``tagslam.yaml``, ``cameras.yaml`` and ``camera_poses.yaml`` (read by
  :mod:`tagvio.interop.tagslam_files` with ``tagslam_yaml`` and ``tagslam_bodies``, the bag's
  topics and stamps by :mod:`tagvio.interop.tagslam_bag`) as ``camchain.yaml``, ``tags.yaml``
  (``tagslam_map``: priors, sizes, detection rules) and ``run.yaml``.
"""

from tagvio.interop.tagslam import TagslamImport, import_tagslam, write_import
from tagvio.interop.tagslam_bag import BagInfo, read_bag_info
from tagvio.interop.tagslam_files import TagslamFiles, read_tagslam

__all__ = [
    "BagInfo",
    "TagslamFiles",
    "TagslamImport",
    "import_tagslam",
    "read_bag_info",
    "read_tagslam",
    "write_import",
]
