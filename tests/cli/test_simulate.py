"""``tagvio simulate`` end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.io.euroc import EurocDataset
from tagvio.io.source import open_source


def test_simulate_writes_a_euroc_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim"
    rc = main(
        [
            "simulate",
            "--scenario",
            "default",
            "--out",
            str(out),
            "--duration",
            "0.3",
            "--seed",
            "4",
            "--set",
            "imu.noise=false",
        ]
    )
    assert rc == 0
    assert "wrote 'default' (0.3 s, seed 4) as euroc" in capsys.readouterr().out
    ds = EurocDataset.open(out)
    assert len(ds.imu()) == 61 and ds.image_times("cam0").tolist() == [
        1_000_000_000_000 + k * 50_000_000 for k in range(7)
    ]
    assert (out / "tags.yaml").is_file() and (out / "mav0" / "cam0" / "tag_detections.csv").is_file()
    gt = ds.ground_truth()
    assert gt is not None
    # imu.noise=false: measurements are exactly clean + bias, so they are smooth sample to sample.
    assert np.abs(np.diff(ds.imu().gyro - gt.b_gyro, axis=0)).max() < 1e-3


def test_simulate_rosbag2_without_images(tmp_path: Path) -> None:
    out = tmp_path / "sim_bag"
    assert (
        main(
            [
                "simulate",
                "--scenario",
                "stereo",
                "--out",
                str(out),
                "--format",
                "rosbag2",
                "--duration",
                "0.5",
                "--no-render",
                "--quiet",
            ]
        )
        == 0
    )
    src = open_source(out)
    assert src.camera_names == ("cam0", "cam1")
    assert len(src.imu()) == 101
    assert not any(type(r).__name__ == "ImageMessage" for r in src.stream())


def test_simulate_reports_bad_scenarios(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: default\nimu: {rate_hz: 200, gyro_nois: 1}\n")
    assert main(["simulate", "--scenario", str(bad), "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert f"tagvio simulate: error: {bad}: imu.gyro_nois: unknown key 'gyro_nois'" in err
    assert not (tmp_path / "x").exists()  # nothing written
    assert main(["simulate", "--scenario", "default", "--out", str(tmp_path / "y"), "--set", "nokey"]) == 1
    assert "expected KEY=VALUE" in capsys.readouterr().err


def test_print_scenario_gives_an_editable_copy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--scenario", "fast", "--print-scenario"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("# Aggressive hand-held motion") and "extends: default" in text
    copy = tmp_path / "my.yaml"
    copy.write_text(text.replace("duration_s: 20.0", "duration_s: 2.0"))
    assert main(["simulate", "--scenario", str(copy), "--out", str(tmp_path / "z"), "--no-render"]) == 0


def test_list_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["default", "tags-sparse", "no-tags", "fast", "long", "stereo"]
    assert "600 s  1 camera(s)" in lines[4] and "2 camera(s)" in lines[5]
