"""TagSLAM's single-camera shared test cases as tagvio inputs, for tests (not an importer).

From a case folder (``tagslam.yaml``, ``cameras.yaml``, ``camera_poses.yaml``, the bags) this writes
a Kalibr ``camchain.yaml`` and a ``tags.yaml`` with tagvio's own writers, following TagSLAM's rules
(rotations are axis-angle vectors; ``camera_poses.yaml`` gives T_body_cam of the rig body; a tag's
pose in a body is T_body_tag; a ``board`` body's tag ``start + row * columns + col`` sits at
``inv(board.pose) * (col, row, 0) * size * (1 + spacing)``). Only static ``simple`` and ``board``
bodies whose pose is known are written as map tags; TagSLAM's world is kept, except for a case whose
rig is static and whose only tags are on one moving board (test 23): there the board is the world
and the camera moves in it. ``reference_*`` read TagSLAM's solution from ``reference.bag``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_inv
from tagvio.io.calibration import CameraCalibration
from tagvio.io.kalibr import write_kalibr_camchain
from tagvio.io.tagmap import TagMap, TagSpec, write_tag_map

FAMILY = "tag36h11"  # every shared case's family (tag_bits 6, TagSLAM's default)


def _yaml(path: Path) -> Any:
    return yaml.safe_load(path.read_text())


def pose_of(d: dict[str, Any]) -> NDArray[np.float64]:
    """T from TagSLAM's ``{position: {x, y, z}, rotation: {x, y, z}}`` (axis-angle)."""
    p, r = d["position"], d["rotation"]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([r["x"], r["y"], r["z"]]).as_matrix()
    T[:3, 3] = [p["x"], p["y"], p["z"]]
    return T


def camera_of(case: Path, name: str = "cam0") -> tuple[CameraCalibration, str]:
    """The camera (model and T_b_c of the rig body) and its tag topic (leading slash added)."""
    c = _yaml(case / "cameras.yaml")[name]
    fx, fy, cx, cy = c["intrinsics"]
    model = {"radtan": "radtan", "plumb_bob": "radtan", "equidistant": "equidistant"}[c["distortion_model"]]
    coeffs = tuple(float(v) for v in c["distortion_coeffs"])
    if model == "radtan" and not any(coeffs):
        model, coeffs = "none", ()
    w, h = c["resolution"]
    cam = PinholeCamera(int(w), int(h), float(fx), float(fy), float(cx), float(cy), model, coeffs)
    T_b_c = pose_of(_yaml(case / "camera_poses.yaml")[name]["pose"])
    topic = str(c["tagtopic"])
    return CameraCalibration(name, cam, T_b_c), topic if topic.startswith("/") else "/" + topic


def _bodies(case: Path) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for item in _yaml(case / "tagslam.yaml")["bodies"]:
        out.update(item)
    return out


def _body_tags(body: dict[str, Any]) -> list[tuple[int, float, NDArray[np.float64]]]:
    """(id, size, T_body_tag) of a body's tags with known poses."""
    out = []
    for t in body.get("tags") or []:
        if "pose" in t:
            out.append((int(t["id"]), float(t.get("size", body.get("default_tag_size"))), pose_of(t["pose"])))
    if body.get("type") == "board":
        b = body["board"]
        T_board_body = pose_of(b["pose"]) if "pose" in b else np.eye(4)
        size, d = float(b["tag_size"]), float(b["tag_size"]) * (1.0 + float(b["tag_spacing"]))
        tid = int(b["tag_start_id"])
        for row in range(int(b["tag_rows"])):
            for col in range(int(b["tag_columns"])):
                T = np.eye(4)
                T[:3, 3] = [col * d, row * d, 0.0]
                out.append((tid, size, se3_inv(T_board_body) @ T))
                tid += 1
    return out


@dataclass(frozen=True)
class CaseFiles:
    camchain: Path
    tags: Path
    topic: str
    tag_size_m: float | None  # the size of tags tagvio estimates (None: every tag is in the map)
    world_body: str | None  # the body that is tagvio's world where it is not TagSLAM's (test 23)


def write_case(case: Path, out: Path) -> CaseFiles:
    """``camchain.yaml`` and ``tags.yaml`` of a single-camera case in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    cal, topic = camera_of(case)
    bodies = _bodies(case)
    rig = _yaml(case / "cameras.yaml")["cam0"]["rig_body"]
    specs: list[TagSpec] = []
    unknown_sizes: list[float] = []
    world_body = None
    if bodies[rig].get("is_static") and not any(
            not b.get("is_static") for n, b in bodies.items() if n != rig and b.get("type") != "board"):
        # static rig watching a moving board: the board is the world, the camera moves in it
        world_body = next(n for n, b in bodies.items() if not b.get("is_static"))
        specs = [TagSpec(FAMILY, i, s, T) for i, s, T in _body_tags(bodies[world_body])]
    else:
        for name, body in bodies.items():
            if name == rig:
                continue
            tags = _body_tags(body)
            if body.get("is_static") and "pose" in body:
                T_w_body = pose_of(body["pose"])
                specs += [TagSpec(FAMILY, i, s, T_w_body @ T) for i, s, T in tags]
            if "default_tag_size" in body:  # the size of its tags that tagvio estimates
                unknown_sizes.append(float(body["default_tag_size"]))
    tag_size = unknown_sizes[0] if unknown_sizes and len(set(unknown_sizes)) == 1 else None
    cam_path, tags_path = out / "camchain.yaml", out / "tags.yaml"
    write_kalibr_camchain(cam_path, [cal], topics={"cam0": "/cam0/image_raw"})
    write_tag_map(tags_path, TagMap(tuple(specs)))
    return CaseFiles(cam_path, tags_path, topic, tag_size, world_body)


def reference_tf(case: Path) -> dict[tuple[str, str], list[tuple[int, NDArray[np.float64]]]]:
    """Every (parent, child) of TagSLAM's ``/tf`` in ``reference.bag``: [(t_ns, T_parent_child)]."""
    from tagvio.geometry.lie import se3_from_pos_quat_xyzw
    from tagvio.io.bag_tf import read_tf_edges
    from tagvio.io.bag_topics import open_reader

    with open_reader(case / "reference.bag") as reader:
        edges = read_tf_edges(reader, "/tf", None)
    return {k: [(int(ti), se3_from_pos_quat_xyzw(pi, qi)) for ti, pi, qi in zip(t, p, q)]
            for k, (t, p, q) in edges.dynamic.items()}
