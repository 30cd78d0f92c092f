"""pipeline.families: the one family rule for recorded detections, its errors, its counts, and
TagSLAM's real messages (families '' and 'mit') run as they are."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from tagvio.errors import ConfigError
from tagvio.io.records import TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import TagMap, TagSpec, read_tag_map, write_tag_map
from tagvio.pipeline.families import FamilyRule, check_families_key, unseen_map_note


def _map(*keys: tuple[str, int]) -> TagMap:
    return TagMap(tuple(TagSpec(f, i, 0.1, np.eye(4)) for f, i in keys))


def _msg(*dets: tuple[str, int]) -> TagDetectionsMessage:
    return TagDetectionsMessage(5, "cam0", tuple(TagDetection(f, i, np.zeros((4, 2))) for f, i in dets))


def test_family_names_resolve_by_the_map_then_the_configuration() -> None:
    assert FamilyRule(_map(("tag25h9", 1)), None).resolve("") == "tag25h9"
    assert FamilyRule(_map(("tag25h9", 1)), ["tag25h9"]).resolve("mit") == "tag25h9"
    assert FamilyRule(None, ["tag16h5"]).resolve("umich") == "tag16h5"
    assert FamilyRule(_map(("tag25h9", 1), ("tag36h11", 2)), ["tag36h11"]).resolve("") == "tag36h11"
    assert FamilyRule(None, None).resolve("tag36h11") == "tag36h11"  # a family name is its family


def test_a_name_without_an_answer_is_an_error_naming_families_and_key() -> None:
    rule = FamilyRule(_map(("tag25h9", 1), ("tag36h11", 2)), None, "run.yaml", {"": 1018, "mit": 3})
    with pytest.raises(ConfigError) as exc:
        rule.resolve("", "bag.bag: recorded tag detections of cam0")
    assert str(exc.value) == (
        "bag.bag: recorded tag detections of cam0: detections give an empty family name, which does not "
        "say their tag family, and neither the tag map nor frontend.families names exactly one. Families "
        "named in the recording: '' (empty): 1018 detections, 'mit': 3 detections; in the tag map: "
        "tag25h9, tag36h11; frontend.families: not set. Set frontend.families to the one family these "
        "detections are of, e.g. 'frontend: {families: [tag36h11]}' in the run configuration (--config)")
    with pytest.raises(ConfigError, match=r"the tag map's family is tag36h11 but frontend.families "
                                          r"\(run.yaml\) is \[tag25h9\]"):
        FamilyRule(_map(("tag36h11", 2)), ["tag25h9"], "run.yaml").resolve("mit")
    with pytest.raises(ConfigError, match=r"x: tag family 'tagfoo' is not a tag family; families: tag36h11"):
        FamilyRule(None, None).resolve("tagfoo", "x")


def test_ids_a_family_does_not_have_are_dropped_and_counted() -> None:
    rule = FamilyRule(_map(("tag36h11", 2)), None)
    out = rule.apply(_msg(("", 2), ("", 586), ("", 587), ("tag36h11", 99999)), "w")
    assert [(d.family, d.tag_id) for d in out.detections] == [("tag36h11", 2), ("tag36h11", 586)]
    assert rule.counts["tag_ids_out_of_range"] == 2
    rule.count([out])
    assert rule.counts["detections:tag36h11"] == 2 and rule.counts["map_detections"] == 1


def test_a_map_never_seen_is_said_with_the_families_seen() -> None:
    rule = FamilyRule(_map(("tag36h11", 40), ("tag36h11", 41)), None, recorded={"": 3})
    rule.count([rule.apply(_msg(("", 1), ("", 2), ("", 3)), "w")])
    assert unseen_map_note(rule.tag_map, rule.counts, rule.recorded) == (
        "no tag of the tag map was ever seen: the detections were of 'tag36h11': 3 detections (the "
        "recording names them '' (empty): 3 detections); the tag map has tag36h11 ids 40, 41. Check the "
        "map's family and ids, or set frontend.families to the family of the detections")
    rule.count([_msg(("tag36h11", 40))])
    assert unseen_map_note(rule.tag_map, rule.counts, rule.recorded) is None


def test_frontend_families_must_exist() -> None:
    check_families_key(["tag36h11", "tag25h9"], "run.yaml")
    with pytest.raises(ConfigError) as exc:
        check_families_key(["tag36h11", "tag36h12"], "run.yaml")
    assert str(exc.value) == ("run.yaml: frontend.families lists 'tag36h12', which is not a tag family; "
                              "use families of tag36h11, tag25h9, tag16h5, tagCircle21h7, tagCircle49h12, "
                              "tagStandard41h12, tagStandard52h13, tagCustom48h12")


def test_frontend_families_is_checked_for_recorded_detections(cam_april_tags: Path, tmp_path: Path) -> None:
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.setup import prepare_run

    cfg = tmp_path / "run.yaml"
    cfg.write_text(yaml.safe_dump({"frontend": {"families": ["tag36h12"]}}))
    with pytest.raises(ConfigError, match=r"run.yaml: frontend.families lists 'tag36h12', which is not a tag "
                                          r"family; use families of tag36h11"):
        prepare_run(cam_april_tags, load_run_config(cfg))


def _case_config(tagslam_case: Callable[[int], Path], n: int, tmp_path: Path,
                 tag_map: TagMap | None = None) -> tuple[Path, Path]:
    from _tagslam_cases import import_case

    case = tagslam_case(n)
    _, run_yaml = import_case(case, tmp_path / "files")
    if tag_map is not None:
        write_tag_map(tmp_path / "files" / "tags.yaml", tag_map)
    return case / "tag_detections.bag", run_yaml


@pytest.mark.parametrize(("n", "recorded", "n_tags"), [(16, "mit", 5), (23, "", 9)])
def test_tagslam_messages_run_as_they_are(tagslam_case: Callable[[int], Path], tmp_path: Path, n: int,
                                          recorded: str, n_tags: int) -> None:
    """TagSLAM's families '' (UMich) and 'mit' take the tag map's family: a state for every frame
    (before: no detection matched the map, 0 states) and every tag seen estimated or in the map."""
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.runner import run
    from tagvio.pipeline.setup import prepare_run

    bag, run_yaml = _case_config(tagslam_case, n, tmp_path)
    assert set(prepare_run(bag, load_run_config(run_yaml)).recorded_families) == {recorded}
    res = run(bag, tmp_path / "out", load_run_config(run_yaml))
    s = res.summary
    assert s["status"] == "complete"
    assert s["states"] == s["frames"] == {16: 297, 23: 372}[n]
    assert len(read_tag_map(tmp_path / "out" / "tags_estimated.yaml")) == n_tags
    assert not any(note.startswith("no tag of the tag map") for note in s["notes"])


def test_a_tagslam_run_whose_map_is_never_seen_says_so(tagslam_case: Callable[[int], Path],
                                                        tmp_path: Path) -> None:
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.runner import run

    bag, run_yaml = _case_config(tagslam_case, 23, tmp_path, _map(("tag36h11", 99)))
    s = run(bag, tmp_path / "out", load_run_config(run_yaml)).summary
    assert s["states"] == 0
    note = next(n for n in s["notes"] if n.startswith("no tag of the tag map"))
    assert note.startswith("no tag of the tag map was ever seen: the detections were of 'tag36h11': ")
    assert "(the recording names them '' (empty): " in note and "the tag map has tag36h11 ids 99." in note


def test_tag_detections_csv_follows_the_same_rule(cam_april_tags: Path, tmp_path: Path) -> None:
    """A dataset folder whose tag_detections.csv names the detector ('mit', empty) runs as the
    original (the tag map's one family), and a config of another family is an error."""
    import shutil

    from tagvio.pipeline.config import RunConfig
    from tagvio.pipeline.runner import run
    from tagvio.pipeline.setup import prepare_run

    data = tmp_path / "data"
    shutil.copytree(cam_april_tags, data)
    for cam, name in (("cam0", "mit"), ("cam1", "")):
        f = data / "mav0" / cam / "tag_detections.csv"
        lines = f.read_text().splitlines()
        rows = [ln.replace(",tag36h11,", f",{name},") for ln in lines[1:]]
        f.write_text("\n".join([lines[0], *rows]) + "\n")
    assert prepare_run(data, RunConfig()).recorded_families.keys() == {"", "mit"}
    s = run(data, tmp_path / "out").summary
    assert s["states"] >= 25 and 0.0 < s["reprojection_rms_px"] < 1.5
    with pytest.raises(ConfigError, match=r"the tag map's family is tag36h11 but frontend.families "
                                          r"\(<config>\) is \[tag25h9\]"):
        prepare_run(data, RunConfig.from_dict({"frontend": {"families": ["tag25h9"]}}))


def test_source_tag_pixel_offset_replaces_the_detectors(tagslam_case: Callable[[int], Path],
                                                        tmp_path: Path) -> None:
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.setup import prepare_run

    bag, run_yaml = _case_config(tagslam_case, 16, tmp_path)
    # the import writes 0: TagSLAM fits its messages' corners as they are (docs/tagslam.md)
    assert prepare_run(bag, load_run_config(run_yaml)).source.tag_pixel_offset == 0.0
    d = yaml.safe_load(run_yaml.read_text())
    d["source"]["tag_pixel_offset"] = -0.5
    run_yaml.write_text(yaml.safe_dump(d))
    assert prepare_run(bag, load_run_config(run_yaml)).source.tag_pixel_offset == -0.5
