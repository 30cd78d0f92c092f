"""TagSLAM's shared test cases as tagvio inputs, for tests: through the importer (``tagvio import
tagslam``), the one reading of TagSLAM's configuration, and TagSLAM's solution from
``reference.bag``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.interop import TagslamImport, import_tagslam, read_bag_info, read_tagslam, write_import


def import_case(case: Path, out: Path, **kw: Any) -> tuple[TagslamImport, Path]:
    """Import a case folder (with its bag) into ``out``: the import and ``out/run.yaml``. A case
    of static cameras watching a moving body runs with the roles swapped: its ``trajectory.tum``
    is the body's pose in TagSLAM's map, ``states.csv`` T_w_b (the world: the body)."""
    result = import_tagslam(read_tagslam(case), read_bag_info(case / "tag_detections.bag"), **kw)
    write_import(result, out, case)
    return result, out / "run.yaml"


def reference_tf(case: Path) -> dict[tuple[str, str], list[tuple[int, NDArray[np.float64]]]]:
    """Every (parent, child) of TagSLAM's ``/tf`` in ``reference.bag``: [(t_ns, T_parent_child)]."""
    from tagvio.geometry.lie import se3_from_pos_quat_xyzw
    from tagvio.io.bag_tf import read_tf_edges
    from tagvio.io.bag_topics import open_reader

    with open_reader(case / "reference.bag") as reader:
        edges = read_tf_edges(reader, "/tf", None)
    return {k: [(int(ti), se3_from_pos_quat_xyzw(pi, qi)) for ti, pi, qi in zip(t, p, q)]
            for k, (t, p, q) in edges.dynamic.items()}


SUITE = Path(__file__).resolve().parents[1] / "benchmarks" / "tagslam_suite.py"


def tagslam_suite() -> Any:
    """``benchmarks/tagslam_suite.py`` as a module: its reprojection of both solutions on the same
    detections (one computation for the suite's table and the tests)."""
    spec = importlib.util.spec_from_file_location("tagslam_suite", SUITE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("tagslam_suite", mod)
    spec.loader.exec_module(mod)
    return mod
