"""docs/config.md stays the reference: its tables are the schema's generated text, its example is a
valid configuration, every key is documented, and what the docs say the defaults are is what they are."""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path

import yaml

from tagvio import schema
from tagvio.estimator.config import EstimatorConfig
from tagvio.frontend.tag_config import TagDetectorConfig
from tagvio.frontend.tag_roi import RoiConfig
from tagvio.frontend.visual_config import VisualConfig
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.config_docs import BEGIN, END, reference, with_reference

DOC = Path(__file__).resolve().parents[2] / "docs" / "config.md"


def test_the_reference_tables_are_the_generated_text() -> None:
    text = DOC.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    assert with_reference(text) == text, (
        f"{DOC} is out of date with the schema: run `tagvio config --docs --write docs/config.md`"
    )


def test_the_example_is_a_valid_configuration() -> None:
    text = DOC.read_text()
    block = re.search(r"```yaml\n(.*?)```", text, re.S)
    assert block is not None
    cfg = RunConfig.from_dict(yaml.safe_load(block.group(1)), source=str(DOC), base_dir=DOC.parent)
    assert cfg.cameras == ("cam0", "cam1") and cfg.source.topics.imu == "/imu0"


def test_every_key_is_documented() -> None:
    undocumented = [k.dotted for k in schema.iter_keys(RunConfig()) if not str(k.meta.get("doc", "")).strip()]
    assert not undocumented, f"keys without a doc in their setting(): {undocumented}"


def _documented_defaults() -> dict[str, str]:
    """``dotted key -> default cell`` of every table in docs/config.md."""
    out: dict[str, str] = {}
    section = ""
    for line in DOC.read_text().splitlines():
        m = re.match(r"^#{2,4} `([a-z_.]+)`$", line)
        if m:
            section = m.group(1) + "."
        elif line.startswith("## Top level"):
            section = ""
        m = re.match(r"^\| `([a-z0-9_]+)` \| [^|]* \| ([^|]*) \|", line)
        if m:
            out[section + m.group(1)] = m.group(2).strip()
    return out


def test_the_documented_defaults_are_the_real_ones() -> None:
    documented = _documented_defaults()
    keys = [k for k in schema.iter_keys(RunConfig()) if not k.is_section]
    assert {k.dotted for k in keys} == set(documented)
    for k in keys:
        if k.meta.get("shown_default"):
            continue  # a default that depends on the input ("dataset `tags.yaml`")
        shown = documented[k.dotted].strip("`")
        real = schema.to_dict(RunConfig())
        for part in k.dotted.split("."):
            real = real[part]
        expected = "null" if real is None else yaml.safe_dump(real, default_flow_style=True).strip()
        expected = expected.removesuffix("\n...").strip()
        assert yaml.safe_load(shown) == yaml.safe_load(expected), (k.dotted, shown, real)
    assert documented["estimator.keyframe_interval_s"] == "`0.2`"


def test_the_estimator_docstring_states_no_default_but_the_real_one() -> None:
    """The docstring once said ``keyframe_interval_s`` defaulted to 0 (it is 0.2): every "(X, the
    default" in it must agree with the field."""
    doc = inspect.getdoc(EstimatorConfig) or ""
    claims = re.findall(r"``([a-z_0-9]+)``:[^`]*?\((-?[0-9.e-]+), the default", doc)
    defaults = {f.name: f.default for f in dataclasses.fields(EstimatorConfig)}
    for name, value in claims:
        assert float(value) == defaults[name], (name, value, defaults[name])


def test_every_frontend_setting_is_reachable_from_the_run_configuration() -> None:
    keys = {k.dotted for k in schema.iter_keys(RunConfig())}

    def leaves(obj: object, prefix: str) -> set[str]:
        out = set()
        for f in dataclasses.fields(obj):  # type: ignore[arg-type]
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                out |= leaves(v, f"{prefix}{f.name}.")
            else:
                out.add(prefix + f.name)
        return out

    wanted = (leaves(VisualConfig(), "frontend.visual.")
              | leaves(TagDetectorConfig(), "frontend.tag_detector.")
              | (leaves(RoiConfig(), "frontend.roi.") - {"frontend.roi.full_frame_interval"}))
    assert wanted - keys == set()
    assert "frontend.tag_full_frame_interval" in keys  # the ROI's full_frame_interval, by its run key
    assert len(wanted) >= 65


def test_the_reference_is_what_tagvio_config_docs_prints(capsys: object) -> None:
    from tagvio.cli.main import main

    assert main(["config", "--docs"]) == 0
    assert capsys.readouterr().out == reference()  # type: ignore[attr-defined]
