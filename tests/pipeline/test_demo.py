"""The demo's output folder: made fresh, replaced only when the demo made it."""

from __future__ import annotations

from pathlib import Path

import pytest

from tagvio.errors import DatasetError
from tagvio.pipeline.demo import DEMO_MARKER, _demo_config, _prepare_folder


def test_a_demo_folder_is_replaced_and_a_foreign_one_refused(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    _prepare_folder(out)
    assert (out / DEMO_MARKER).is_file()
    (out / "data" / "mav0").mkdir(parents=True)
    (out / "run").mkdir()
    (out / "run" / "summary.json").write_text("{}")
    (out / "report.html").write_text("old")
    (out / "notes.txt").write_text("the user's")
    _prepare_folder(out)  # a second demo: its own outputs go, anything else stays
    assert not (out / "data").exists() and not (out / "run").exists() and not (out / "report.html").exists()
    assert (out / "notes.txt").read_text() == "the user's"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "data").mkdir()
    with pytest.raises(DatasetError, match="is not a folder made by tagvio demo"):
        _prepare_folder(foreign)
    assert (foreign / "data").is_dir()
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(DatasetError, match="is not a folder"):
        _prepare_folder(f)


def test_alignment_follows_the_simulated_map_frame(tmp_path: Path) -> None:
    (tmp_path / "sim_truth.yaml").write_text(
        "T_w_m: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
    )
    assert _demo_config(tmp_path).evaluation.align == "none"
    (tmp_path / "sim_truth.yaml").write_text(
        "T_w_m: [[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
    )
    assert _demo_config(tmp_path).evaluation.align == "se3"
    assert _demo_config(tmp_path / "missing").evaluation.align == "se3"
