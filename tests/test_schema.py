"""tagvio.schema: dataclasses as the configuration schema (read, check, echo, override, document)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tagvio import schema
from tagvio.errors import ConfigError
from tagvio.schema import Context, setting


@dataclass(frozen=True)
class Inner:
    size: int = setting(3, lo=1, hi=8, doc="an integer in 1..8")
    gain: float = setting(0.5, gt=0.0, doc="a positive number")
    tags: tuple[str, ...] = setting((), doc="names")


@dataclass(frozen=True)
class Outer:
    mode: str = setting("a", choices=("a", "b"), doc="`a` or `b`")
    ratio: float = setting(0.25, lo=0.0, hi=1.0, doc="a fraction")
    enabled: bool = setting(True, doc="a switch")
    path: Path | None = setting(None, doc="a file")
    limit: float | None = setting(None, lo=0.0, doc="optional bound")
    sizes: Mapping[int, float] = setting(default_factory=dict, doc="per id")
    inner: Inner = setting(default_factory=Inner, doc="a section")
    tuned: Inner = setting(default_factory=lambda: Inner(size=5), doc="a section whose defaults differ")
    internal: int = setting(7, key=False)
    plain: int = field(default=1)  # a field without setting(): still a key, undocumented

    def __post_init__(self) -> None:
        if self.mode == "b" and not self.enabled:
            raise ConfigError("mode b needs enabled: true")


CTX = Context("run.yaml", Path("/cfg"))


def _err(data: object) -> str:
    with pytest.raises(ConfigError) as e:
        schema.parse(Outer, data, CTX)
    return str(e.value)


def test_defaults_and_nested_defaults_of_the_enclosing_instance() -> None:
    assert schema.parse(Outer, None) == Outer()
    cfg = schema.parse(Outer, {"tuned": {"gain": 2}, "inner": {"size": 4}}, CTX)
    assert cfg.tuned == Inner(size=5, gain=2.0)  # size stays the section's default (5), not Inner's (3)
    assert cfg.inner == Inner(size=4)
    assert isinstance(cfg.tuned.gain, float)


def test_values_are_converted() -> None:
    cfg = schema.parse(Outer, {"path": "calib/x.yaml", "sizes": {7: 1}, "inner": {"tags": "a, b"},
                               "limit": None, "plain": 3}, CTX)
    assert cfg.path == Path("/cfg/calib/x.yaml")  # relative to the file's folder
    assert cfg.sizes == {7: 1.0} and cfg.inner.tags == ("a", "b") and cfg.limit is None and cfg.plain == 3
    assert schema.parse(Outer, {"inner": {"tags": ["x"]}}).inner.tags == ("x",)
    # PyYAML (YAML 1.1) reads 1e-4 as a string: a number written so is a number
    assert schema.parse(Outer, {"inner": {"gain": "1e-4"}, "limit": "2E3"}).inner == Inner(gain=1e-4)
    assert schema.parse(Outer, {"limit": "2E3"}).limit == 2000.0
    assert "'ratio' must be a finite number, got 1e" in _err({"ratio": "1e"})


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"mdoe": "a"}, "run.yaml: unknown key 'mdoe'; did you mean 'mode'? (known keys under the top level: "
                        "mode, ratio, enabled, path, limit, sizes, inner, tuned, plain)"),
        ({"inner": {"sise": 2}}, "run.yaml: unknown key 'inner.sise'; did you mean 'inner.size'?"),
        ({"internal": 3}, "run.yaml: unknown key 'internal'"),
        ({"mode": "c"}, "run.yaml: 'mode' = 'c' is not one of: a, b"),
        ({"ratio": 2}, "run.yaml: 'ratio' = 2 is out of range [0.0, 1.0]"),
        ({"ratio": "x"}, "run.yaml: 'ratio' must be a finite number, got x"),
        ({"ratio": float("nan")}, "run.yaml: 'ratio' must be a finite number, got nan"),
        ({"enabled": "yes"}, "run.yaml: 'enabled' must be true or false, got 'yes'"),
        ({"inner": {"size": 9}}, "run.yaml: 'inner.size' = 9 must be at most 8"),
        ({"inner": {"size": 0}}, "run.yaml: 'inner.size' = 0 must be at least 1"),
        ({"inner": {"size": 2.5}}, "run.yaml: 'inner.size' must be an integer, got 2.5"),
        ({"inner": {"size": True}}, "run.yaml: 'inner.size' must be an integer, got True"),
        ({"inner": {"gain": 0}}, "run.yaml: 'inner.gain' = 0 must be greater than 0.0"),
        ({"inner": {"tags": [1]}}, "run.yaml: 'inner.tags[0]' must be a non-empty string, got 1"),
        ({"inner": [1]}, "run.yaml: 'inner' must be a mapping, got list [1]"),
        ({"limit": -1}, "run.yaml: 'limit' = -1 is out of range [0.0, inf]"),
        ({"enabled": None}, "run.yaml: 'enabled' must not be null (allowed: bool)"),
        ({"sizes": [1]}, "run.yaml: 'sizes' must be a mapping, got list [1]"),
        ({"path": 3}, "run.yaml: 'path' must be a path (a non-empty string), got 3"),
        ({"mode": "b", "enabled": False}, "run.yaml: mode b needs enabled: true"),
        ([1], "run.yaml: a run configuration is a mapping of keys, got list"),
    ],
)
def test_errors_name_the_file_and_the_dotted_key(data: object, message: str) -> None:
    assert message in _err(data)


def test_to_dict_round_trips_and_leaves_out_what_is_not_a_key() -> None:
    cfg = schema.parse(Outer, {"mode": "b", "path": "/x", "sizes": {3: 0.5}, "tuned": {"tags": ["t"]}})
    d = schema.to_dict(cfg)
    assert d["path"] == "/x" and d["tuned"] == {"size": 5, "gain": 0.5, "tags": ["t"]} and "internal" not in d
    assert schema.parse(Outer, d) == cfg


def test_dotted_overrides_are_checked_like_the_file() -> None:
    cfg = schema.apply_overrides(Outer(), ["inner.size=6", "tuned.tags=[p, q]", "limit=null", "mode=b"])
    assert cfg.inner.size == 6 and cfg.tuned.tags == ("p", "q") and cfg.limit is None and cfg.mode == "b"
    assert cfg.tuned.size == 5  # untouched keys keep their values
    with pytest.raises(ConfigError, match=r"^--set inner\.sise=2: unknown key 'inner\.sise'; did you mean "
                                          r"'inner\.size'\?"):
        schema.apply_overrides(Outer(), ["inner.sise=2"])
    with pytest.raises(ConfigError, match=r"^--set inner\.size=99: 'inner\.size' = 99 must be at most 8$"):
        schema.apply_overrides(Outer(), ["inner.size=99"])
    with pytest.raises(ConfigError, match=r"^--set: 'inner\.size' is not KEY=VALUE"):
        schema.apply_overrides(Outer(), ["inner.size"])
    with pytest.raises(ConfigError, match=r"^--set: 'inner\.size=\[1': the value is not valid YAML"):
        schema.apply_overrides(Outer(), ["inner.size=[1"])
    with pytest.raises(ConfigError, match=r"^--set mode\.x=1: 'mode' is a value, not a section: set it with "
                                          r"--set mode=VALUE$"):
        schema.apply_overrides(Outer(), ["mode.x=1"])


def test_parse_assignment_reads_the_value_as_yaml() -> None:
    assert schema.parse_assignment("a.b=16") == ("a.b", 16)
    assert schema.parse_assignment("a=[x, y]") == ("a", ["x", "y"])
    assert schema.parse_assignment("a=") == ("a", None)
    assert schema.parse_assignment("a= true ") == ("a", True)


def test_reference_shows_types_defaults_and_sections() -> None:
    md = schema.reference_markdown(Outer())
    assert "| `mode` | `a`, `b` | `a` | `a` or `b` |" in md
    assert "| `ratio` | number, 0..1 | `0.25` | a fraction |" in md
    assert "| `limit` | number >= 0, or null | null | optional bound |" in md
    assert "## `tuned`\n\nA section whose defaults differ" in md
    # the default shown is the enclosing default's, not the class's
    tuned = md[md.index("## `tuned`"):]
    assert "| `size` | integer, 1..8 | `5` | an integer in 1..8 |" in tuned
    assert "| `gain` | number > 0 | `0.5` | a positive number |" in tuned
    assert "internal" not in md


def test_a_type_without_a_rule_is_a_programming_error() -> None:
    @dataclass(frozen=True)
    class Odd:
        x: complex = setting(1j, doc="no rule for complex numbers")

    with pytest.raises(TypeError, match="no rule for the type"):
        schema.parse(Odd, {"x": 2j})


@dataclass(frozen=True)
class SelfChecked:
    """A class that checks its own values (as EstimatorConfig does, to keep its messages)."""

    __schema_checks_values__ = False
    names: tuple[str, ...] = setting((), doc="names")
    sigma: float = setting(1.0, doc="a positive number")

    def __post_init__(self) -> None:
        if not isinstance(self.sigma, float) or self.sigma <= 0:
            raise ConfigError(f"sec.sigma must be a positive number, got {self.sigma!r}")


def test_a_class_may_check_its_own_values() -> None:
    cfg = schema.parse(SelfChecked, {"names": ["a"], "sigma": "1e-3"}, CTX, "sec.")
    assert cfg == SelfChecked(names=("a",), sigma=1e-3)
    with pytest.raises(ConfigError, match=r"^run\.yaml: sec\.sigma must be a positive number, got 'x'$"):
        schema.parse(SelfChecked, {"sigma": "x"}, CTX, "sec.")
    with pytest.raises(ConfigError, match=r"^run\.yaml: unknown key 'sec\.sigam'; did you mean 'sec\.sigma'"):
        schema.parse(SelfChecked, {"sigam": 1.0}, CTX, "sec.")
