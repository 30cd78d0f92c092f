"""Tag maps (tags.yaml): the real AprilGrid map, round trips, and the errors for bad entries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import CalibrationError
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import TagMap, TagSpec, read_tag_map, write_tag_map

ENTRY = "{family: tag36h11, id: %d, size: 0.088, position: [0.1, 0.2, 0.0], quat_xyzw: [0, 0, 0, 1]}"


def _map(tmp_path: Path, *entries: str) -> Path:
    p = tmp_path / "tags.yaml"
    p.write_text("tags:\n" + "".join(f"  - {e}\n" for e in entries))
    return p


def test_real_aprilgrid_map(cam_april_tags: Path) -> None:
    m = read_tag_map(cam_april_tags / "tags.yaml")
    assert len(m) == 36 and m.families == ("tag36h11",)
    assert {t.tag_id for t in m.tags} == set(range(36))
    assert all(t.size == 0.088 for t in m.tags)
    t7 = m.get("tag36h11", 7)
    assert t7 is not None and np.allclose(t7.T_m_t[:3, 3], [0.1584, 0.1584, 0.0])
    t35 = m.get("tag36h11", 35)
    assert t35 is not None
    # Corners in the conventions' order: bottom-left first, counter-clockwise seen from the front.
    assert np.allclose(t35.corners_m()[0], [0.616 - 0.044, 0.616 - 0.044, 0.0])
    assert np.allclose(t35.corners_m()[2], [0.616 + 0.044, 0.616 + 0.044, 0.0])


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    tags = tuple(
        TagSpec(fam, i, float(rng.uniform(0.02, 0.3)), se3_exp(rng.normal(size=6)))
        for i, fam in enumerate(["tag36h11", "tag25h9", "tagStandard41h12", "tag36h11"])
    )
    src = TagMap(tags)
    p = tmp_path / "out" / "tags.yaml"
    write_tag_map(p, src, comment="estimated\nby a test")
    assert p.read_text().startswith("# estimated\n# by a test\ntags:\n")
    back = read_tag_map(p)
    assert [t.key for t in back.tags] == [t.key for t in src.tags]
    for a, b in zip(src.tags, back.tags):
        assert a.size == b.size
        assert np.array_equal(a.T_m_t[:3, 3], b.T_m_t[:3, 3])  # positions exact
        assert np.allclose(a.T_m_t, b.T_m_t, atol=1e-15, rtol=0)  # rotation via the quaternion
    write_tag_map(tmp_path / "empty.yaml", TagMap(()))
    assert len(read_tag_map(tmp_path / "empty.yaml")) == 0


def test_duplicate_tags(tmp_path: Path) -> None:
    with pytest.raises(
        CalibrationError, match=r"tags\.yaml: tags\[2\] \(tag36h11 id 0\) duplicates tags\[0\]"
    ):
        read_tag_map(_map(tmp_path, ENTRY % 0, ENTRY % 1, ENTRY % 0))
    dup = TagMap((TagSpec("tag36h11", 3, 0.1, np.eye(4)), TagSpec("tag36h11", 3, 0.1, np.eye(4))))
    with pytest.raises(CalibrationError, match="tag36h11 id 3 appears twice"):
        write_tag_map(tmp_path / "x.yaml", dup)


def test_bad_entries_name_the_tag_index(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match=r"tags\[1\]: missing size; each tag needs family, id, size"):
        read_tag_map(_map(tmp_path, ENTRY % 0, (ENTRY % 1).replace("size: 0.088, ", "")))
    with pytest.raises(
        CalibrationError,
        match=r"tags\[0\] \(family tag36h11, id 0\): quat_xyzw \[0\.0, 0\.0, "
        r"0\.0, 2\.0\] has norm 2",
    ):
        read_tag_map(_map(tmp_path, (ENTRY % 0).replace("[0, 0, 0, 1]", "[0, 0, 0, 2]")))
    with pytest.raises(
        CalibrationError, match=r"tags\[0\]: unknown family '36h11' \(did you mean 'tag36h11'\?\)"
    ):
        read_tag_map(_map(tmp_path, (ENTRY % 0).replace("tag36h11", "36h11")))
    with pytest.raises(CalibrationError, match=r"tags\[0\]: unknown keys \['orientation'\]"):
        read_tag_map(_map(tmp_path, (ENTRY % 0).replace("}", ", orientation: 1}")))
    with pytest.raises(CalibrationError, match=r"tags\[0\]\.size must be > 0"):
        read_tag_map(_map(tmp_path, (ENTRY % 0).replace("0.088", "-0.088")))
    with pytest.raises(CalibrationError, match=r"tags\[0\]\.position has 2 values, expected 3"):
        read_tag_map(_map(tmp_path, (ENTRY % 0).replace("[0.1, 0.2, 0.0]", "[0.1, 0.2]")))
    (tmp_path / "t2.yaml").write_text("tag: []\n")
    with pytest.raises(CalibrationError, match=r"t2\.yaml: unknown top-level keys \['tag'\]"):
        read_tag_map(tmp_path / "t2.yaml")


def test_slightly_rounded_quaternion_is_normalized(tmp_path: Path) -> None:
    m = read_tag_map(_map(tmp_path, (ENTRY % 0).replace("[0, 0, 0, 1]", "[0.707107, 0, 0, 0.707107]")))
    R = m.tags[0].T_m_t[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.allclose(R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-6)


def test_tag_priors_round_trip(tmp_path: Path) -> None:
    T = se3_exp(np.array([0.1, -0.2, 0.3, 1.0, 2.0, 3.0]))
    m = TagMap((
        TagSpec("tag36h11", 0, 0.1, T),
        TagSpec("tag36h11", 1, 0.1, T, (0.01, 0.01, 0.01), (0.002, 0.002, 0.002)),
        TagSpec("tag36h11", 2, 0.1, T, (0.01, 0.02, 0.03), (0.001, 0.002, 0.003)),
    ))
    path = tmp_path / "tags.yaml"
    write_tag_map(path, m)
    text = path.read_text()
    assert "position_sigma_m: 0.01, rotation_sigma_rad: 0.002}" in text
    assert "position_sigma_m: [0.01, 0.02, 0.03]" in text
    back = read_tag_map(path)
    assert [t.has_prior for t in back.tags] == [False, True, True]
    assert back.tags[0].position_sigma_m is None and back.tags[0].rotation_sigma_rad is None
    assert back.tags[1].position_sigma_m == (0.01, 0.01, 0.01)
    assert back.tags[2].rotation_sigma_rad == (0.001, 0.002, 0.003)
    np.testing.assert_allclose(back.tags[2].T_m_t, T, atol=1e-12)


@pytest.mark.parametrize(("extra", "message"), [
    ("position_sigma_m: 0.01", "(family tag36h11, id 3): position_sigma_m without rotation_sigma_rad"),
    ("rotation_sigma_rad: 0.01", "(family tag36h11, id 3): rotation_sigma_rad without position_sigma_m"),
    ("position_sigma_m: 0, rotation_sigma_rad: 0.01", "field tags[0].position_sigma_m must be > 0"),
    ("position_sigma_m: [0.1, 0.1], rotation_sigma_rad: 0.01",
     "field tags[0].position_sigma_m has 2 values, expected 3"),
    ("position_sigma_m: [0.1, -1, 0.1], rotation_sigma_rad: 0.01",
     "tags[0].position_sigma_m must be > 0 (a standard deviation)"),
])
def test_bad_tag_priors_name_the_field(tmp_path: Path, extra: str, message: str) -> None:
    path = tmp_path / "tags.yaml"
    path.write_text("tags:\n  - {family: tag36h11, id: 3, size: 0.1, position: [0, 0, 0], "
                    f"quat_xyzw: [0, 0, 0, 1], {extra}}}\n")
    with pytest.raises(CalibrationError) as e:
        read_tag_map(path)
    assert message in str(e.value)
    assert str(path) in str(e.value)


def test_tag_spec_needs_both_sigmas() -> None:
    with pytest.raises(CalibrationError, match="give both position_sigma_m and rotation_sigma_rad"):
        TagSpec("tag36h11", 0, 0.1, np.eye(4), (0.1, 0.1, 0.1), None)


def test_ids_beyond_a_familys_codes_are_rejected(tmp_path: Path) -> None:
    p = tmp_path / "tags.yaml"
    row = "tags:\n  - {{family: {f}, id: {i}, size: 0.1, position: [0, 0, 0], quat_xyzw: [0, 0, 0, 1]}}\n"
    p.write_text(row.format(f="tag36h11", i=586))
    assert read_tag_map(p).tags[0].tag_id == 586
    p.write_text(row.format(f="tag36h11", i=99999))
    with pytest.raises(CalibrationError) as exc:
        read_tag_map(p)
    assert str(exc.value) == f"{p}: tags[0]: id 99999 does not exist in tag36h11, whose ids are 0 to 586"
    p.write_text(row.format(f="tag16h5", i=30))
    with pytest.raises(CalibrationError, match=r"id 30 does not exist in tag16h5, whose ids are 0 to 29"):
        read_tag_map(p)


def test_family_code_counts_are_the_apriltag_librarys() -> None:
    """TAG_FAMILY_CODES equals ``apriltag_family_t.ncodes`` of the AprilTag 3 library (pyapriltags)."""
    import ctypes

    from tagvio.io.tagmap import TAG_FAMILIES, TAG_FAMILY_CODES

    pyapriltags = pytest.importorskip("pyapriltags")
    lib = pyapriltags.Detector(families="tag36h11").libc

    class Family(ctypes.Structure):  # the head of apriltag_family_t
        _fields_ = [("ncodes", ctypes.c_uint32), ("codes", ctypes.c_void_p)]

    assert set(TAG_FAMILY_CODES) == set(TAG_FAMILIES)
    for family, n in TAG_FAMILY_CODES.items():
        create = getattr(lib, f"{family}_create")
        create.restype = ctypes.POINTER(Family)
        fam = create()
        try:
            assert fam.contents.ncodes == n, family
        finally:
            getattr(lib, f"{family}_destroy")(fam)
