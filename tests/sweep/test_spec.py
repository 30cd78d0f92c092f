"""The sweep file: every cell's configuration checked before anything runs (no Ray needed)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tagvio.errors import ConfigError
from tagvio.sweep.spec import load_sweep


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "sweep.yaml"
    p.write_text(text)
    return p


def test_grid_is_every_combination_per_recording(tmp_path: Path) -> None:
    (tmp_path / "rec").mkdir()
    (tmp_path / "base.yaml").write_text("estimator:\n  pixel_sigma_px: 0.5\n")
    spec = load_sweep(_write(tmp_path, """
recordings:
  - path: rec
  - scenario: default
    seeds: [0, 1]
    duration_s: 3
config: base.yaml
set:
  estimator.huber_k: 3.0
grid:
  mode: [tags]
  estimator.batch_size: [4, 8]
"""))
    assert [r.key for r in spec.recordings] == ["rec", "default-3s-seed0", "default-3s-seed1"]
    assert [r.label for r in spec.recordings] == ["rec", "default-3s", "default-3s"]
    assert spec.recordings[0].path == tmp_path / "rec"
    assert [s.label for s in spec.settings] == ["mode=tags;estimator.batch_size=4",
                                                "mode=tags;estimator.batch_size=8"]
    assert len(spec.cells) == 6
    c = spec.cells[1]
    assert c.cell_id == "rec/set1"
    assert (c.config.estimator.batch_size, c.config.estimator.pixel_sigma_px, c.config.estimator.huber_k) \
        == (8, 0.5, 3.0)
    assert not spec.recordings[1].render  # every setting is `tags`: the simulator's detections


def test_a_mode_with_images_renders_the_simulated_recordings(tmp_path: Path) -> None:
    spec = load_sweep(_write(tmp_path, "recordings: [{scenario: default}]\ngrid: {mode: [tags, tags+vo]}\n"))
    assert spec.recordings[0].render and spec.recordings[0].seed == 0
    assert [c.config.mode for c in spec.cells] == ["tags", "tags+vo"]


@pytest.mark.parametrize(("text", "message"), [
    ("recordings: [{scenario: default}]\ngird: {mode: [tags]}\n",
     r"sweep.yaml: unknown key 'gird' \(did you mean 'grid'\?\)"),
    ("recordings: [{scenario: default}]\ngrid: {estimator.batch_sise: [4]}\n",
     r"sweep.yaml: grid estimator.batch_sise=4: .*'estimator.batch_sise'.*batch_size"),
    ("recordings: [{scenario: default}]\ngrid: {estimator.batch_size: [1]}\n",
     r"sweep.yaml: grid estimator.batch_size=1: .*batch_size"),
    ("recordings: [{path: nowhere}]\n", r"recordings\[0\].path: recording .*nowhere not found"),
    ("recordings: [{scenario: nosuch}]\n", r"recordings\[0\].scenario: .*nosuch"),
    ("recordings: [{scenario: default, seeds: [-1]}]\n", r"recordings\[0\].seeds must be non-negative"),
    ("recordings: [{scenario: default, sed: 1}]\n", r"recordings\[0\]: unknown key 'sed' \(did you mean"),
    ("recordings: [{scenario: default}, {scenario: default}]\n", r"recordings named alike \(default-seed0\)"),
    ("recordings: []\n", r"'recordings' must be a non-empty list"),
    ("recordings: [{scenario: default}]\ncell_timeout_s: 0\n", r"'cell_timeout_s' must be a positive number"),
    ("recordings: [{scenario: default}]\nsettings: {mode: tags}\n", r"'settings' must be a non-empty list"),
    ("recordings: [{scenario: default}]\nconfig: none.yaml\n",
     r"config: run configuration .*none.yaml not found"),
])
def test_errors_name_the_file_and_key_before_anything_runs(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_sweep(_write(tmp_path, text))


def test_listed_settings_times_the_grid(tmp_path: Path) -> None:
    spec = load_sweep(_write(tmp_path, """
recordings: [{scenario: default}]
settings:
  - {mode: tags}
  - {mode: tags+vo, estimator.vo_pixel_sigma_px: 0.5}
grid: {estimator.batch_size: [4, 8]}
"""))
    assert [s.label for s in spec.settings] == [
        "mode=tags;estimator.batch_size=4", "mode=tags;estimator.batch_size=8",
        "mode=tags+vo;estimator.vo_pixel_sigma_px=0.5;estimator.batch_size=4",
        "mode=tags+vo;estimator.vo_pixel_sigma_px=0.5;estimator.batch_size=8"]
    assert spec.cells[3].config.estimator.vo_pixel_sigma_px == 0.5 and spec.recordings[0].render


@pytest.mark.parametrize("name", ["vo_acceptance.yaml", "vo_no_tags.yaml"])
def test_the_benchmarks_sweep_files_are_valid(name: str) -> None:
    spec = load_sweep(Path(__file__).resolve().parents[2] / "benchmarks" / "sweeps" / name)
    assert spec.cells and all(c.recording.render for c in spec.cells)


def test_a_recording_is_rendered_where_its_own_configuration_needs_images(tmp_path: Path) -> None:
    (tmp_path / "vo.yaml").write_text("mode: tags+vo\n")
    spec = load_sweep(_write(tmp_path, """
recordings:
  - {scenario: default, name: a}
  - {scenario: default, name: b, config: vo.yaml}
  - {scenario: default, name: c, config: vo.yaml, render: false}
"""))
    assert [r.render for r in spec.recordings] == [False, True, False]
    assert [c.recording.render for c in spec.cells] == [False, True, False]


def test_a_list_value_is_one_setting_in_a_list_of_one(tmp_path: Path) -> None:
    spec = load_sweep(_write(tmp_path, "recordings: [{scenario: stereo}]\n"
                                       "grid: {cameras: [[cam0], [cam0, cam1]]}\n"))
    assert [s.label for s in spec.settings] == ["cameras=[cam0]", "cameras=[cam0, cam1]"]
    assert [c.config.cameras for c in spec.cells] == [("cam0",), ("cam0", "cam1")]
