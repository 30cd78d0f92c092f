"""The run's visual odometry frame frontend (pipeline.vo.VoFrameFrontend through measurement_stream) on
a simulated EuRoC folder with rendered images: tags detected in the images, map points measured,
feedback from the estimator, in the threaded producer as in the run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.frames import FrameAssembler
from tagvio.pipeline.measure import threaded
from tagvio.pipeline.setup import prepare_run
from tagvio.pipeline.vo import VoFrameFrontend, feedback_from, for_mode, vo_estimator


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "rendered"
    simulate(load_scenario("default"), out, duration_s=3.0, seed=1, render=True, detections=False)
    return out


@pytest.mark.parametrize("in_thread", [False, True])
def test_stream_measures_tags_and_map_points(rendered: Path, in_thread: bool) -> None:
    setup = prepare_run(rendered, RunConfig())
    assert setup.detections == {"cam0": "images"}
    assembler = FrameAssembler(setup.cameras, [], wait_for_imu=setup.use_imu)
    m = Map()
    fe = VoFrameFrontend(setup, m)
    est = vo_estimator(setup.rig, setup.tag_map, setup.estimator, m)
    from tagvio.pipeline.measure import measurement_stream

    items = measurement_stream(setup, assembler, fe)
    frames = 0
    with_points = 0
    last = None
    for item in threaded(items, maxsize=16) if in_thread else items:
        if isinstance(item, ImuSample):
            est.add_imu(item)
            continue
        frames += 1
        fm = for_mode("tags+vo", item.measurements, est.initialized)
        assert set(fm.tags) == {"cam0"} and set(fm.points) == {"cam0"}
        with_points += int(np.sum(fm.points["cam0"].has_position) > 0)
        res = est.add_frame(fm)
        fe.post_feedback(feedback_from(est))
        if res.state is not None:
            last = res.state
        assert item.frontend_ms > 0 and fe.last_timing["matching"] > 0
    assert frames == 61
    assert with_points > 15  # the first second is still: no parallax, no map point yet
    assert est.counts["vo_observations"] > 500
    assert fe.visual.status_counts["ok"] > 50
    gt = setup.source.ground_truth()
    assert gt is not None and last is not None
    k = int(np.argmin(np.abs(gt.t_ns - last.t_ns)))
    assert np.linalg.norm(last.T_w_b[:3, 3] - gt.p_w_b[k]) < 0.01
    assert fe.visual.totals()["status_ok"] > 50
