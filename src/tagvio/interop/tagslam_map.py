"""TagSLAM's tags as tagvio's tag map and detection rules (part of :mod:`tagvio.interop.tagslam`):
tags of static bodies with a pose as priors in ``tags.yaml``, the sizes of tags tagvio estimates,
and which ids a run uses (``source.ignore_tags``, ``source.tag_ids``, ``source.tag_id_remap``)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.lie import se3_adjoint, se3_inv, se3_to_pos_quat_xyzw
from tagvio.interop.tagslam_files import TagslamBody, TagslamFiles, TagslamPose, TagslamTag
from tagvio.io.tagmap import TagMap, TagSpec

__all__ = ["tag_map_and_rules", "tag_prior", "time_rules"]

FloatArray = NDArray[np.float64]


def _sigmas(cov: FloatArray) -> FloatArray:
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def tag_prior(
    body: TagslamBody, T_b_t: TagslamPose
) -> tuple[FloatArray, tuple[float, float, float] | None, tuple[float, float, float] | None]:
    """T_map_tag and its prior sigmas (position per map axis, rotation per tag axis) or (None, None)
    when both the body's and the tag's noise are zero (a fixed tag)."""
    assert body.pose is not None
    T_m_b = body.pose.T
    T_m_t = T_m_b @ T_b_t.T
    cov = np.zeros((6, 6))
    if body.pose.cov is not None:  # T_m_b Exp(xb) T_b_t = T_m_t Exp(Ad(T_t_b) xb)
        Ad = se3_adjoint(se3_inv(T_b_t.T))
        cov += Ad @ body.pose.cov @ Ad.T
    if T_b_t.cov is not None:
        cov += T_b_t.cov
    if not np.any(cov > 1e-24):
        return T_m_t, None, None
    rot = _sigmas(cov[:3, :3])
    R = T_m_t[:3, :3]
    pos = _sigmas(R @ cov[3:, 3:] @ R.T)  # a right perturbation moves the position by R v
    rot, pos = np.maximum(rot, 1e-9), np.maximum(pos, 1e-9)
    return T_m_t, (float(pos[0]), float(pos[1]), float(pos[2])), (float(rot[0]), float(rot[1]), float(rot[2]))


def _board(tags: list[TagslamTag]) -> dict[str, Any]:
    """``estimator.tag_boards`` entry of a static body without a pose: its tags' T_body_tag and
    their largest noise in the body (TagSLAM's ``tag_position_noise`` / ``tag_rotation_noise``)."""
    rot, pos = 0.0, 0.0
    out: dict[int, list[float]] = {}
    for t in tags:
        assert t.pose is not None
        if t.pose.cov is not None:
            s = _sigmas(t.pose.cov)
            rot, pos = max(rot, float(s[:3].max())), max(pos, float(s[3:].max()))
        p, q = se3_to_pos_quat_xyzw(t.pose.T)
        out[t.tag_id] = [float(v) for v in p] + [float(v) for v in q]
    return {"sigma_pos_m": pos, "sigma_rot_rad": rot, "tags": out}


def tag_map_and_rules(
    files: TagslamFiles,
    rig: TagslamBody,
    mapped: list[str],
    unsupported: list[str],
    src: dict[str, Any],
    est: dict[str, Any],
    frontend: dict[str, Any],
) -> TagMap:
    specs: list[TagSpec] = []
    unknown_sizes: dict[int, float] = {}
    moving_ids: list[int] = []
    static_ids: list[int] = []
    seen: dict[int, str] = {}
    boards: dict[str, dict[str, Any]] = {}
    for body in files.bodies:
        for t in body.tags:
            if t.tag_id in seen:
                unsupported.append(
                    f"tag {t.tag_id} of body {body.name!r}: already on body {seen[t.tag_id]!r} "
                    "(TagSLAM keeps the first too); left out"
                )
                continue
            seen[t.tag_id] = body.name
            if not body.is_static:
                moving_ids.append(t.tag_id)
                continue
            static_ids.append(t.tag_id)
            if body.pose is not None and t.pose is not None:
                T_m_t, pos, rot = tag_prior(body, t.pose)
                specs.append(TagSpec(t.family, t.tag_id, t.size, T_m_t, pos, rot))
            else:
                unknown_sizes[t.tag_id] = t.size
        if body.is_static and body.pose is None and body.tags:
            laid = [t for t in body.tags if t.pose is not None and seen.get(t.tag_id) == body.name]
            if len(laid) >= 2:
                boards[body.name] = _board(laid)
                how = (
                    f"its {len(laid)} tags are estimated as one rigid body, tied by their poses in the "
                    "body (estimator.tag_boards)"
                )
            else:
                how = "its tags are estimated"
            mapped.append(f"static body {body.name!r} without a pose: {how}")
        if body.ignore_tags and body.name != files.default_body:
            unsupported.append(
                f"bodies.{body.name}.ignore_tags: TagSLAM applies the ignore_tags of the default "
                "body only (to tags listed nowhere); no effect here either"
            )
    others = [b.name for b in files.bodies if not b.is_static and b.name != rig.name and b.tags]
    if others:
        unsupported.append(
            f"moving bodies {', '.join(others)}: tagvio estimates one moving body (the rig "
            f"{rig.name!r}); their tags are ignored (source.ignore_tags)"
        )
    if any(t.tag_id in moving_ids for t in rig.tags):
        mapped.append(f"tags on the rig body {rig.name!r} are ignored (source.ignore_tags)")
    default = files.body(files.default_body) if files.default_body else None
    if default is not None and default.is_static:
        est["estimate_unknown_tags"] = True
        est["tag_size_m"] = default.default_tag_size
        ignore = sorted(set(moving_ids) | (set(default.ignore_tags) - set(seen)))
        if ignore:
            src["ignore_tags"] = ignore
        mapped.append(
            f"tags listed nowhere join the default body {default.name!r}: estimated, size "
            f"{default.default_tag_size:g} m (estimator.tag_size_m)"
        )
    else:
        if default is not None:
            unsupported.append(
                f"default_body {default.name!r} is moving: tags listed nowhere would join it; "
                "they are ignored (source.tag_ids lists the static tags)"
            )
        else:
            mapped.append("no default_body: tags listed nowhere are ignored, as in TagSLAM (source.tag_ids)")
        src["tag_ids"] = sorted(static_ids)
        if unknown_sizes:
            est["estimate_unknown_tags"] = True
            est["tag_size_m"] = Counter(unknown_sizes.values()).most_common(1)[0][0]
        else:
            est["estimate_unknown_tags"] = False
    if boards:
        est["tag_boards"] = boards
    common = est.get("tag_size_m")
    sizes = {i: s for i, s in sorted(unknown_sizes.items()) if s != common}
    if sizes:
        est["tag_sizes_m"] = sizes
        mapped.append(f"{len(sizes)} tags estimated with their own size (estimator.tag_sizes_m)")
    families = {s.family for s in specs} | {t.family for b in files.bodies for t in b.tags}
    if len(families) == 1:
        frontend["families"] = [families.pop()]  # the family rule then names "" / mit detections
    elif families:
        unsupported.append(
            f"tags of several families ({', '.join(sorted(families))}): TagSLAM matches "
            "detections by id; tagvio takes the family the messages name"
        )
    n_prior = sum(1 for s in specs if s.has_prior)
    mapped.append(
        f"{len(specs)} tags of static bodies with a pose in tags.yaml ({n_prior} as priors of "
        "their TagSLAM noise), T_map_tag = T_map_body T_body_tag"
    )
    return TagMap(tuple(specs))


def time_rules(
    files: TagslamFiles, names: Mapping[str, str], tol_ms: float, src: dict[str, Any], mapped: list[str]
) -> None:
    margin = round(tol_ms * 1e6)
    entries: list[Any] = list(src.get("ignore_tags", []))
    for sq in files.squashes:
        e: dict[str, Any] = {"ids": list(sq.tags)}
        if sq.camera:
            e["camera"] = names.get(sq.camera, sq.camera)
        if sq.t_ns is not None:
            e["start_ns"], e["end_ns"] = sq.t_ns - margin, sq.t_ns + margin
        entries.append(e)
    if files.squashes:
        mapped.append(f"squash: {len(files.squashes)} entries in source.ignore_tags")
    if entries:
        src["ignore_tags"] = entries
    remaps = []
    for r in files.remaps:
        e = {"id": r.tag_id, "to": r.remap_id, "start_ns": r.start_ns, "end_ns": r.end_ns}
        if r.camera:
            e["camera"] = names.get(r.camera, r.camera)
        remaps.append(e)
    if remaps:
        src["tag_id_remap"] = remaps
        mapped.append(f"tag_id_remap: {len(remaps)} entries in source.tag_id_remap")
