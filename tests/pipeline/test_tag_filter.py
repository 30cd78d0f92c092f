"""Source-level rules on tag detections: ignore, remap during given times, allow-list, family."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.types import FrameMeasurements
from tagvio.io.records import TagDetection, TagDetectionsMessage
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.tag_filter import IgnoreRule, RemapRule, TagFilter

C = np.zeros((4, 2))


def _msg(cam: str, t: int, *ids: int, family: str = "tag36h11") -> TagDetectionsMessage:
    return TagDetectionsMessage(t, cam, tuple(TagDetection(family, i, C) for i in ids))


def _ids(m: TagDetectionsMessage) -> list[tuple[str, int]]:
    return [(d.family, d.tag_id) for d in m.detections]


def test_rules_in_tagslams_order() -> None:
    f = TagFilter(
        ignore=[
            IgnoreRule(frozenset({3})),
            IgnoreRule(frozenset({4}), camera="cam1", start_ns=10, end_ns=20),
        ],
        remap=[RemapRule(5, 105, start_ns=100, end_ns=200), RemapRule(6, 3, camera="cam0")],
        keep_ids=[1, 3, 4, 5, 105],
    )
    # 3 dropped always; 4 only on cam1 in [10, 20]; 5 -> 105 in [100, 200]; 6 -> 3 on cam0 (after the
    # ignore rules: the remapped id is kept); 7 not in the allow-list
    assert _ids(f.message(_msg("cam0", 15, 1, 3, 4, 5, 6, 7))) == [
        ("tag36h11", 1),
        ("tag36h11", 4),
        ("tag36h11", 5),
        ("tag36h11", 3),
    ]
    assert _ids(f.message(_msg("cam1", 15, 4, 5, 6))) == [("tag36h11", 5)]
    assert _ids(f.message(_msg("cam1", 150, 4, 5))) == [("tag36h11", 4), ("tag36h11", 105)]
    assert _ids(f.message(_msg("cam1", 200, 5))) == [("tag36h11", 105)]  # the window includes its end
    assert _ids(f.message(_msg("cam1", 201, 5))) == [("tag36h11", 5)]
    assert f.counts == {"tags_ignored": 2, "tags_remapped": 3, "tags_not_listed": 2}
    fm = f.frame(FrameMeasurements(15, {"cam0": _msg("cam0", 15, 3, 1), "cam1": _msg("cam1", 15, 4)}))
    assert _ids(fm.tags["cam0"]) == [("tag36h11", 1)] and _ids(fm.tags["cam1"]) == []
    assert f.notes()[0] == "4 tag detections dropped by source.ignore_tags"


def test_no_rules_leave_frames_untouched() -> None:
    f = TagFilter()
    fm = FrameMeasurements(1, {"cam0": _msg("cam0", 1, 1)})
    assert not f.active and f.frame(fm) is fm


def test_run_config_keys_parse_and_round_trip() -> None:
    d = {
        "source": {
            "ignore_tags": [3, {"ids": [4, 5], "camera": "cam1", "start_ns": 10, "end_ns": 20}],
            "tag_id_remap": [{"id": 5, "to": 105, "start_ns": 100, "end_ns": 200}],
            "tag_ids": [1, 3],
            "odometry_frame": {"position": [0.01, 0, 0], "quat_xyzw": [0, 0, 1, 0]},
        }
    }
    cfg = RunConfig.from_dict(d, source="run.yaml")
    s = cfg.source
    assert s.ignore_tags == (IgnoreRule(frozenset({3})), IgnoreRule(frozenset({4, 5}), "cam1", 10, 20))
    assert s.tag_id_remap == (RemapRule(5, 105, None, 100, 200),) and s.tag_ids == (1, 3)
    assert s.odometry_frame == (0.01, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    assert s.tag_filter().active
    none = RunConfig.from_dict({"source": {"topics": {"ground_truth": ""}}})
    assert none.source.topics.ground_truth == "" and RunConfig.from_dict(none.to_dict()) == none
    assert RunConfig.from_dict({}).source.topics.ground_truth is None  # chosen automatically


@pytest.mark.parametrize(
    ("source", "message"),
    [
        (
            {"ignore_tags": [{"ids": [1], "camera": "cam0", "from_ns": 3}]},
            "unknown key 'source.ignore_tags[0].from_ns' (known keys under source.ignore_tags[0]: ids, "
            "camera, start_ns, end_ns)",
        ),
        (
            {"ignore_tags": [{"camera": "cam0"}]},
            "'source.ignore_tags[0]' needs ids: a list of the tag ids to drop",
        ),
        (
            {"tag_id_remap": [{"id": 5}]},
            "'source.tag_id_remap[0]' needs id (as detected) and to (the tag it stands for)",
        ),
        (
            {"tag_id_remap": [{"id": 5, "to": 6, "start_ns": 9, "end_ns": 2}]},
            "'source.tag_id_remap[0]': start_ns 9 is after end_ns 2",
        ),
        ({"tag_ids": [1, -2]}, "'source.tag_ids[1]' must be an integer >= 0, got -2"),
        (
            {"odometry_frame": {"position": [0, 0, 0], "quat_xyzw": [0, 0, 0, 2]}},
            "'source.odometry_frame.quat_xyzw' has norm 2; it must be a unit quaternion",
        ),
    ],
)
def test_bad_rules_name_the_key(source: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"source": source}, source="run.yaml")
    assert str(e.value) == f"run.yaml: {message}"
