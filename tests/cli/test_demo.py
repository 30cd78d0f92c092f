"""``tagvio demo``: simulate, run, evaluate, report; replaces only its own earlier output."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tagvio.cli.main import main
from tagvio.pipeline.demo import DEMO_MARKER


def test_demo_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration", "3", "--seed", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "tag detections: simulator (true projections + 0.3 px noise)" in printed
    assert "==> ATE" in printed and "real-time factor" in printed
    assert "NEES (online pose, 6 DoF): mean" in printed
    assert f"report: {out / 'report.html'}" in printed
    s = json.loads((out / "run" / "summary.json").read_text())
    assert s["status"] == "complete" and s["ate"]["translation_m"]["rmse"] < 0.01
    assert (out / "data" / "mav0" / "imu0" / "data.csv").is_file()
    html = (out / "report.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and "data:image/png;base64" in html
    assert (out / DEMO_MARKER).is_file()


def test_demo_refuses_a_folder_it_did_not_make(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "mine.txt").write_text("keep me")
    assert main(["demo", "--out", str(tmp_path), "--duration", "1", "--quiet"]) == 1
    assert "is not a folder made by tagvio demo" in capsys.readouterr().err
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_demo_on_rendered_images(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration", "1.2", "--render", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "tag detections: AprilTag detector on rendered images" in printed
    assert "cam0 detected in images" in printed
    s = json.loads((out / "run" / "summary.json").read_text())
    assert s["tag_detections"] == {"cam0": "images"} and s["status"] == "complete"
    assert not (out / "data" / "mav0" / "cam0" / "tag_detections.csv").exists()
    assert s["states"] > 0 and s["ate"]["translation_m"]["rmse"] < 0.01
