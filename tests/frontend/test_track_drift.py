"""Tracks do not slide on the texture: on the simulator's rendered ``default`` scene each
observation stays on the scene point its track was created on (its first observation's ray cast
from the true pose, projected with the true pose of the later frame), thanks to the refinement
against reference patches (tagvio.frontend.patches); frame-to-frame KLT alone drifts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagvio.frontend.patches import PatchConfig
from tagvio.frontend.tracker import KltConfig
from tagvio.frontend.visual import VisualConfig, VisualFrontend
from tagvio.mapping.map import Map
from tagvio.mapping.truth import TrackDrift, track_drift
from tagvio.sim import generate, load_scenario

CAM = "cam0"


@pytest.fixture(scope="module")
def sequence():  # type: ignore[no-untyped-def]
    """2.5 s of the default scene while it moves (after the 1 s standstill): 50 frames."""
    rec = generate(load_scenario("default"), seed=0, duration_s=4.0)
    times = rec.frame_times_ns[CAM][30:80].tolist()
    return rec, [(int(t), rec.render(CAM, int(t))) for t in times]


def _drift(sequence, config: VisualConfig) -> TrackDrift:  # type: ignore[no-untyped-def]
    rec, frames = sequence
    cal = rec.rig.cameras[0]
    T_b_c = np.asarray(cal.T_b_c)
    m = Map(max_retired=100_000)  # every removed point too
    fe = VisualFrontend(cal.camera, CAM, m, config)
    for t, img in frames:
        res = fe.process(img, t, rec.pose_at(t) @ T_b_c)
        assert res.status in ("first_frame", "ok")
    pts = [*m.points(), *m.retired()]
    return track_drift(pts, cal.camera, lambda t: rec.pose_at(int(t)) @ T_b_c, rec.world.intersect)


def test_tracks_stay_on_their_scene_point(sequence) -> None:  # type: ignore[no-untyped-def]
    d = _drift(sequence, VisualConfig())
    old = d.age >= 20
    assert old.sum() > 2000  # ~100 tracks followed for 20-49 frames
    # measured: median 0.062 px at ages 1-19, 0.072 px at 20-49 (90th percentile 0.24 px)
    assert np.median(d.err_px[~old]) < 0.1, d.by_age()
    assert np.median(d.err_px[old]) < 0.11, d.by_age()
    assert np.percentile(d.err_px[old], 90) < 0.35, d.by_age()
    # frame-to-frame KLT alone on the same frames: the error grows with the track's age
    # (measured: median 0.045 px at age 1, 0.49 px at 10-19, 0.63 px at 20-49)
    klt = _drift(sequence, replace(VisualConfig(), klt=KltConfig(), patches=PatchConfig(enabled=False)))
    klt_old = klt.age >= 20
    assert np.median(klt.err_px[klt_old]) > 5 * np.median(d.err_px[old]), klt.by_age()
