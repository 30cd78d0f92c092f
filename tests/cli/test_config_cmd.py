"""``tagvio config``: the effective configuration (--show) and the generated reference (--docs)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from tagvio.cli.main import main
from tagvio.pipeline.config import RunConfig, load_run_config
from tagvio.pipeline.config_docs import BEGIN, END, reference

Cap = pytest.CaptureFixture[str]


def test_show_prints_the_file_with_the_settings_applied(tmp_path: Path, capsys: Cap) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text("mode: tags+vo\nestimator:\n  batch_size: 12\nsource:\n  tag_map: tags.yaml\n")
    assert main(["config", "--show", "--config", str(cfg), "--set", "estimator.batch_size=16",
                 "--set", "frontend.visual.klt.levels=4"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    back = RunConfig.from_dict(shown)
    assert back.mode == "tags+vo" and back.estimator.batch_size == 16 and back.frontend.visual.klt.levels == 4
    assert back.source.tag_map == tmp_path / "tags.yaml"  # resolved against the file's folder
    settings = ["estimator.batch_size=16", "frontend.visual.klt.levels=4"]
    assert back == load_run_config(cfg).with_settings(settings)


def test_show_names_a_bad_setting(capsys: Cap) -> None:
    assert main(["config", "--show", "--set", "output.static_every_frame=3"]) == 1
    err = capsys.readouterr().err
    assert err == ("tagvio config: error: --set output.static_every_frame=3: unknown key "
                   "'output.static_every_frame'; did you mean 'output.static_every_frames'? "
                   "(known keys under output: static_every_frames, covariance, invert_trajectory)\n")


def test_docs_write_replaces_the_generated_part_only(tmp_path: Path, capsys: Cap) -> None:
    md = tmp_path / "config.md"
    md.write_text(f"# intro\n\n{BEGIN}\nstale\n{END}\n\n## after\n")
    assert main(["config", "--docs", "--write", str(md)]) == 0
    assert md.read_text() == f"# intro\n\n{BEGIN}\n\n{reference()}\n{END}\n\n## after\n"
    md.write_text("# no markers\n")
    assert main(["config", "--docs", "--write", str(md)]) == 1
    assert "no generated reference section" in capsys.readouterr().err
