"""Scenario files: every built-in one loads; bad files get clear errors before any rendering."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import ScenarioError
from tagvio.sim import SCENARIOS, load_scenario
from tagvio.sim.scenario import SCENARIO_DIR


@pytest.mark.parametrize("name", SCENARIOS)
def test_builtin_scenarios_load(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    assert s.source == str(SCENARIO_DIR / f"{name}.yaml")
    assert s.cameras and s.cameras[0].camera.width == 752 and s.cameras[0].camera.height == 480
    assert s.imu.rate_hz == 200.0 and s.cameras[0].rate_hz == 20.0
    expected = {
        "default": 30.0,
        "tags-sparse": 40.0,
        "no-tags": 30.0,
        "fast": 20.0,
        "long": 600.0,
        "stereo": 30.0,
    }
    assert s.duration_s == expected[name]
    assert len(s.cameras) == (2 if name == "stereo" else 1)
    assert (len(s.world.all_tags()) == 0) == (name == "no-tags")


def test_extends_and_overrides() -> None:
    fast = load_scenario("fast")
    assert fast.render.blur_samples == 5 and fast.world == load_scenario("default").world
    s = load_scenario("default", overrides={"imu.noise": False, "duration_s": 5, "render.noise_sigma": 0.0})
    assert not s.imu.errors.noise and s.duration_s == 5.0 and s.render.noise_sigma == 0.0
    assert s.imu.errors.gyro_noise_density == 1.6968e-4


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "bad.yaml"
    p.write_text("extends: default\n" + body)
    return p


@pytest.mark.parametrize(
    ("body", "pattern"),
    [
        ("colour: red\n", r"bad\.yaml: colour: unknown key 'colour'"),
        ("imu:\n  gyro_noise: 1.0\n", r"bad\.yaml: imu\.gyro_noise: unknown key"),
        ("trajectory:\n  yaw_deg: {base: 1, wobble: 2}\n", r"trajectory\.yaw_deg\.wobble: unknown key"),
        (
            "world:\n  tags:\n    - {family: tag36h11, id: 1, size: 0.1, plane: floor, center: [1, 1],"
            " color: 3}\n",
            r"world\.tags\[0\]\.color: unknown key",
        ),
        ("render:\n  blur: 3\n", r"render\.blur: unknown key"),
        ("imu:\n  rate_hz: 0\n", r"imu\.rate_hz: must be >= 1"),
        (
            "cameras:\n  - {preset: euroc_cam0, rate_hz: 400}\n",
            r"cameras\[0\]\.rate_hz: camera rate 400 Hz exceeds",
        ),
        ("cameras:\n  - {preset: euroc_cam0, rate_hz: -20}\n", r"cameras\[0\]\.rate_hz: must be > 0"),
        (
            "render:\n  exposure_time_s: 0.06\n",
            r"render\.exposure_time_s: 0\.06 s is not shorter than the frame",
        ),
        ("duration_s: -1\n", r"duration_s: must be > 0"),
        ("cameras:\n  - {preset: euroc_cam9}\n", r"cameras\[0\]\.preset: unknown preset 'euroc_cam9'"),
        ("cameras:\n  - {name: cam0}\n", r"cameras\[0\]\.resolution: missing"),
        (
            "cameras:\n  - {preset: euroc_cam0, T_b_c: [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}\n",
            r"cameras\[0\]\.T_b_c: not a rigid transform",
        ),
        (
            "world:\n  tags:\n"
            "    - {family: tag36h11, id: 1, size: 0.2, plane: wall_north, center: [4, 1.5]}\n"
            "    - {family: tag36h11, id: 2, size: 0.2, plane: wall_north, center: [4.2, 1.6]}\n",
            r"world\.tags: tag tag36h11:2 overlaps tag36h11:1 on plane 'wall_north'",
        ),
        (
            "world:\n  tags:\n    - {family: tag36h11, id: 1, size: 0.2, plane: wall_north, center: [4, 1]}\n"
            "    - {family: tag36h11, id: 1, size: 0.2, plane: wall_north, center: [2, 1]}\n",
            r"tag tag36h11:1 appears twice",
        ),
        (
            "world:\n  tags:\n"
            "    - {family: tag36h11, id: 1, size: 0.2, plane: wall_north, center: [0.05, 1]}\n",
            r"does not fit on plane 'wall_north'",
        ),
        (
            "world:\n  tags:\n    - {family: tag36h11, id: 1, size: 0.2, plane: attic, center: [1, 1]}\n",
            r"on plane 'attic', which does not exist",
        ),
        (
            "world:\n  tags:\n    - {family: tag16h5, id: 1, size: 0.2, plane: floor, center: [1, 1]}\n",
            r"unknown family 'tag16h5'",
        ),
        (
            "world:\n  tags:\n    - {family: tag25h9, id: 99, size: 0.2, plane: floor, center: [1, 1]}\n",
            r"tag id 99 out of range for tag25h9",
        ),
        ("world:\n  tag_map_frame: wall_up\n", r"world\.tag_map_frame: 'wall_up' is neither"),
        (
            "trajectory:\n  x: {base: 0.0, terms: [[5.0, 0.1, 0]]}\n",
            r"trajectory: the body leaves the room at t =",
        ),
        ("trajectory:\n  x: {terms: [[0.1, 100, 0]]}\n", r"trajectory\.x\.terms\[0\]: frequency 100 Hz"),
        # No room, and the only box is behind the camera: it sees nothing at all.
        (
            "world:\n  room: null\n  grids: []\n  tags: []\n  boxes:\n"
            "    - {name: b, center: [0, -3, 1], size: [1, 1, 1]}\n",
            r"cameras: camera cam0 sees no surface of the world at any time",
        ),
    ],
)
def test_bad_scenarios_are_rejected_with_a_clear_message(tmp_path: Path, body: str, pattern: str) -> None:
    p = _write(tmp_path, body)
    with pytest.raises(ScenarioError, match=pattern) as info:
        load_scenario(p)
    assert str(p) in str(info.value)


def test_unknown_scenario_name_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(
        ScenarioError, match=re.escape("'nope' is neither a built-in name (default, tags-sparse")
    ):
        load_scenario("nope")
    p = tmp_path / "broken.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match=r"broken\.yaml: line 2, column 1: invalid YAML"):
        load_scenario(p)


def test_tag_map_on_a_wall_is_not_gravity_aligned(tmp_path: Path) -> None:
    p = _write(tmp_path, "world:\n  tag_map_frame: wall_north\n")
    s = load_scenario(p)
    from tagvio.sim import generate

    rec = generate(s, duration_s=1.0)
    # The map frame's z is the wall normal (horizontal), so gravity is not along -z_m.
    np.testing.assert_allclose(rec.T_w_m[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)
    # T_w_m T_m_t is the same tag pose in the world as with a world-frame map.
    ref = generate(load_scenario("default"), duration_s=1.0)
    for t in rec.tag_map.tags:
        T_ref = ref.tag_map.get(*t.key)
        assert T_ref is not None
        np.testing.assert_allclose(rec.T_w_m @ t.T_m_t, T_ref.T_m_t, atol=1e-12)


def test_scenarios_show_tags_as_described() -> None:
    from tagvio.sim import generate

    def in_view(name: str) -> np.ndarray:
        rec = generate(load_scenario(name), seed=0)
        return np.array([len(m.detections) > 0 for m in rec.tag_detections["cam0"]])

    default = in_view("default")
    assert default.mean() > 0.95  # tags in view most of the time
    sparse = in_view("tags-sparse")
    assert sparse[:40].all()  # the first 2 s
    assert 0.1 < sparse.mean() < 0.4  # ... and only at moments afterwards
    runs = np.flatnonzero(np.diff(sparse.astype(int)) == 1)  # tags coming back into view
    assert len(runs) >= 2
    assert not in_view("no-tags").any()
