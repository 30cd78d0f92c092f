"""Both poses of a new tag, and the choice between them, where a tag must be created early.

A small or far tag seen by a camera that hardly moved has two IPPE poses that reproject its
corners almost equally well (the planar pose ambiguity; its two solutions differ by a flip of the
tag's normal about the viewing ray). :class:`~tagvio.estimator.measurements.PendingTags` waits for
parallax before it creates such a tag. Where the estimator would otherwise lose the frame (every
tag it sees is still pending: TagSLAM's test_8, whose map tag leaves the view after 19 frames),
the pending tags are created from the sightings they have, and the ambiguity is decided here:

0. a pending tag whose sightings already rule out one branch (:func:`decided`: the other's
   corners fit worse by ``DECIDE_CHI2`` sigma^2) is created then, parallax or not;
1. :func:`tag_hypotheses`: per tag, the best candidate over all its sightings (both IPPE solutions
   of each, placed through the sighting's camera pose) and the best one of the other branch (its
   rotation more than ``BRANCH_DEG`` away), each with its RMS over the sightings;
2. :func:`choose_jointly`: the combination of the tags' hypotheses that also explains the
   frame that forced them: per camera of the frame, the camera pose the most of its tags agree on
   (:func:`~tagvio.estimator.tag_pnp.consistent_tags_pose`); a combination where one tag's flip
   disagrees with the others' pose pays for it. With one tag in the frame the frame says nothing
   (its own pose fits either) and the sightings decide.

The full batch (its robust first stage) revises what the frames after that still contradict.
"""

from __future__ import annotations

import itertools
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.pnp import pnp_tag_candidates, reprojection_rms_px
from tagvio.estimator.tag_pnp import consistent_tags_pose, per_tag_rms_px
from tagvio.io.tagmap import tag_corners

__all__ = ["BRANCH_DEG", "DECIDE_CHI2", "DECIDE_MIN_SIGHTINGS", "MAX_JOINT", "Hypothesis", "choose_jointly",
           "decided", "tag_hypotheses"]

FloatArray = NDArray[np.float64]
K = TypeVar("K", bound=Hashable)

BRANCH_DEG = 5.0  # candidates further apart in rotation are the other IPPE branch
MAX_JOINT = 4  # tags whose hypotheses are combined (the others take their best)
DECIDE_MIN_SIGHTINGS = 3  # sightings before the branches may decide a tag without parallax
DECIDE_CHI2 = 25.0  # the other branch's extra squared corner error (in sigma^2) that rules it out


@dataclass(frozen=True)
class Hypothesis:
    """A world pose ``T_w_t`` of a tag, its corner RMS (px) over ``n`` sightings."""

    T_w_t: FloatArray
    rms_px: float
    n: int


def _angle_deg(A: FloatArray, B: FloatArray) -> float:
    c = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def tag_hypotheses(sightings: Sequence[tuple[Any, FloatArray, FloatArray]], size: float,
                   max_rms_px: float) -> list[Hypothesis]:
    """Up to two poses of a tag from its ``sightings`` (camera, corners (4, 2), T_w_c): the
    candidate with the smallest RMS over them all, and the best of the other branch, those within
    ``max_rms_px``; best first."""
    P = tag_corners(size)
    cands = [Twc @ T for cam, c, Twc in sightings for T in pnp_tag_candidates(cam, c, size)]
    scored: list[tuple[float, FloatArray]] = []
    for T in cands:
        e2 = [reprojection_rms_px(cam, np.linalg.inv(Twc) @ T, P, c) ** 2 for cam, c, Twc in sightings]
        rms = float(np.sqrt(np.mean(e2)))
        if np.isfinite(rms) and rms <= max_rms_px:
            scored.append((rms, T))
    scored.sort(key=lambda s: s[0])
    if not scored:
        return []
    best = scored[0]
    out = [Hypothesis(best[1], best[0], len(sightings))]
    other = next((s for s in scored[1:] if _angle_deg(s[1], best[1]) > BRANCH_DEG), None)
    if other is not None:
        out.append(Hypothesis(other[1], other[0], len(sightings)))
    return out


def decided(hyps: Sequence[Hypothesis], sigma_px: float) -> bool:
    """Whether the sightings rule out the other IPPE branch: none fits within the limit, or its
    corners' squared error exceeds the best's by ``DECIDE_CHI2`` sigma^2 (over all ``4 n``
    corners), with at least ``DECIDE_MIN_SIGHTINGS`` sightings."""
    if not hyps or hyps[0].n < DECIDE_MIN_SIGHTINGS:
        return False
    if len(hyps) < 2:
        return True
    extra = 4 * hyps[0].n * (hyps[1].rms_px**2 - hyps[0].rms_px**2) / sigma_px**2
    return bool(extra >= DECIDE_CHI2)


def choose_jointly(hyps: Mapping[K, list[Hypothesis]], frame: Sequence[tuple[K, Any, str, FloatArray]],
                   sizes: Mapping[K, float], max_rms_px: float) -> dict[K, FloatArray]:
    """One pose per tag of ``hyps``: the combination of hypotheses with the smallest cost, the
    sightings' squared RMS (times their count) plus, per camera of ``frame`` ((tag, camera model,
    camera name, corners)), the squared corner RMS of its tags at the pose they agree on (a tag
    outside that agreement at most ``(3 max_rms_px)^2`` per corner)."""
    keys = [k for k in hyps if hyps[k]]
    amb = sorted((k for k in keys if len(hyps[k]) > 1), key=lambda k: -hyps[k][0].n)[:MAX_JOINT]
    cap = (3.0 * max_rms_px) ** 2
    by_cam: dict[str, list[tuple[K, Any, FloatArray]]] = {}
    for key, cam, name, c in frame:
        if hyps.get(key):
            by_cam.setdefault(name, []).append((key, cam, c))
    best: tuple[float, dict[K, FloatArray]] | None = None
    for combo in itertools.product(*[range(len(hyps[k])) for k in amb]):
        pick = {k: hyps[k][0] for k in keys}
        pick.update({k: hyps[k][j] for k, j in zip(amb, combo)})
        cost = sum(h.n * h.rms_px**2 for h in pick.values())
        for views in by_cam.values():
            cam = views[0][1]
            P = [pick[k].T_w_t[:3, :3] @ tag_corners(sizes[k]).T for k, _, _ in views]
            P_w = [(p + pick[k].T_w_t[:3, 3:4]).T for p, (k, _, _) in zip(P, views)]
            uv = [np.asarray(c, dtype=np.float64) for _, _, c in views]
            found = consistent_tags_pose(cam, P_w, uv, max_rms_px)
            if found is None:
                cost += 4.0 * cap * len(views)
                continue
            r = per_tag_rms_px(cam, found[0], np.stack(P_w), np.stack(uv))
            cost += 4.0 * float(np.sum(np.minimum(np.where(np.isfinite(r), r, np.inf) ** 2, cap)))
        if best is None or cost < best[0]:
            best = (cost, {k: h.T_w_t for k, h in pick.items()})
    return best[1] if best is not None else {}
