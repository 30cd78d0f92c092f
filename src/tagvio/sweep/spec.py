"""The sweep file: recordings x settings, read and checked before anything runs.

A sweep file (YAML; relative paths are resolved against its folder)::

    recordings:
      - path: data/V1_01_easy        # an EuRoC folder or a bag, as `tagvio run` takes it
        config: v101.yaml            # optional: this recording's run configuration (instead of `config`)
        name: v101                   # optional label (default: the folder's or file's name)
      - scenario: default            # simulated on the worker (no data moved)
        seeds: [0, 1, 2]             # or seed: 0 (default)
        duration_s: 10               # optional (default: the scenario's)
        render: false                # images (default: where one of its cells needs them)
    config: base.yaml                # optional base run configuration
    set:                             # optional: overrides of every cell
      estimator.pixel_sigma_px: 0.3
    grid:                            # every combination is one setting
      mode: [tags, tags+vo]
      estimator.batch_size: [4, 8]
    settings:                        # optional: named combinations instead of (or times) the grid
      - {mode: tags}
      - {mode: tags+vo, estimator.vo_pixel_sigma_px: 0.5}
    retries: 2                       # optional: Ray's retries of a cell whose worker died
    cell_reports: true               # optional: each cell's report.html (seconds of plotting per cell)
    rpe_delta_m: 1.0                 # optional: the RPE's segment length (m), as `tagvio report --delta`
    cell_timeout_s: 600              # optional: a cell running longer is stopped and recorded failed

Every cell's configuration is built here (:func:`plan`), with the run configuration's own checks
(:meth:`~tagvio.pipeline.config.RunConfig.with_settings`): an unknown key of the sweep file, an
override key the run configuration does not have, a bad value, and a missing recording or
configuration file are :class:`~tagvio.errors.ConfigError` s naming the file and the key.
"""

from __future__ import annotations

import difflib
import itertools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tagvio.errors import ConfigError, TagvioError
from tagvio.io.yamlio import load_yaml
from tagvio.pipeline.config import RunConfig, load_run_config

__all__ = [
    "Cell",
    "Recording",
    "Setting",
    "SweepError",
    "SweepSpec",
    "format_value",
    "load_sweep",
    "plan",
    "yaml_value",
]

_TOP_KEYS = ("recordings", "config", "set", "settings", "grid", "retries", "cell_reports", "rpe_delta_m",
             "cell_timeout_s")
_PATH_KEYS = ("path", "config", "name")
_SCENARIO_KEYS = ("scenario", "seed", "seeds", "duration_s", "render", "config", "name")


class SweepError(TagvioError):
    """A sweep that cannot run (Ray missing, an output folder in use, a cluster not reached)."""


@dataclass(frozen=True)
class Recording:
    """One input of the sweep: a recording on disk (``path``) or a simulated one (``scenario``,
    ``seed``, ``duration_s``, ``render``), made on the worker into ``DIR/recordings/<key>``."""

    label: str  # the ``recording`` column (seeds of one scenario share it)
    key: str  # unique per input, names its folders
    path: Path | None = None
    scenario: str | None = None
    seed: int | None = None
    duration_s: float | None = None
    render: bool | None = False  # None: decided by the cells' modes (:func:`load_sweep`)
    config: Path | None = None

    @property
    def simulated(self) -> bool:
        return self.scenario is not None


@dataclass(frozen=True)
class Setting:
    """One combination of the grid: ``items`` are ``--set`` items (``key=value``, value as YAML)."""

    index: int
    overrides: tuple[tuple[str, Any], ...]

    @property
    def items(self) -> list[str]:
        return [f"{k}={yaml_value(v)}" for k, v in self.overrides]

    @property
    def label(self) -> str:
        """``key=value;...`` (the ``overrides`` column); ``(base)`` for an empty grid."""
        return ";".join(f"{k}={format_value(v)}" for k, v in self.overrides) or "(base)"


@dataclass(frozen=True)
class Cell:
    """One run: a recording with one setting, its configuration checked and resolved."""

    recording: Recording
    setting: Setting
    config: RunConfig

    @property
    def cell_id(self) -> str:
        return f"{self.recording.key}/set{self.setting.index}"


@dataclass(frozen=True)
class SweepSpec:
    """The sweep file, read: recordings, settings, Ray's retries and where it came from."""

    source: Path
    recordings: tuple[Recording, ...]
    settings: tuple[Setting, ...]
    cells: tuple[Cell, ...]
    retries: int = 2
    cell_reports: bool = True
    rpe_delta_m: float = 1.0
    cell_timeout_s: float | None = None
    base_config: Path | None = None  # `config:`
    fixed: tuple[str, ...] = ()  # `set:` as --set items


def yaml_value(v: Any) -> str:
    """``v`` as the YAML text of a ``--set KEY=VALUE`` item (``tags+vo``, ``8``, ``[cam0]``)."""
    import yaml

    text = yaml.safe_dump(v, default_flow_style=True, width=1 << 30).strip()
    text = text.removesuffix("...").strip()
    return text if "\n" not in text and yaml.safe_load(text) == v else json.dumps(v)


def format_value(v: Any) -> str:
    """A grid value as the ``overrides`` column shows it (``tags+vo``, ``8``, ``true``, ``[cam0]``):
    the YAML of a ``--set`` item, so that ``--set KEY=VALUE`` of the column is the setting."""
    return yaml_value(v)


def _unknown(source: str, where: str, key: str, known: Sequence[str]) -> ConfigError:
    near = difflib.get_close_matches(key, known, n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    return ConfigError(f"{source}: {where}unknown key {key!r}{hint}; known: {', '.join(known)}")


def _path(value: Any, base: Path, source: str, key: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{source}: {key!r} must be a path, got {value!r}")
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", text).strip("_") or "recording"


def _as_list(value: Any) -> list[Any]:
    return list(value) if isinstance(value, (list, tuple)) else [value]


def _recordings(items: Any, base: Path, source: str) -> list[Recording]:
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{source}: 'recordings' must be a non-empty list of recordings "
                          "(each with `path:` or `scenario:`)")
    out: list[Recording] = []
    for i, item in enumerate(items):
        where = f"recordings[{i}]"
        if not isinstance(item, Mapping) or ("path" in item) == ("scenario" in item):
            raise ConfigError(f"{source}: {where}: give either `path:` (an EuRoC folder or a bag) or "
                              "`scenario:` (a simulator scenario), not both or neither")
        config = _path(item["config"], base, source, f"{where}.config") if "config" in item else None
        if config is not None and not config.is_file():
            raise ConfigError(f"{source}: {where}.config: run configuration {config} not found")
        name = item.get("name")
        if name is not None and (not isinstance(name, str) or not name.strip()):
            raise ConfigError(f"{source}: {where}.name must be a non-empty text, got {name!r}")
        if "path" in item:
            for k in item:
                if k not in _PATH_KEYS:
                    raise _unknown(source, f"{where}: ", str(k), _PATH_KEYS)
            p = _path(item["path"], base, source, f"{where}.path")
            if not p.exists():
                raise ConfigError(f"{source}: {where}.path: recording {p} not found; fix the path "
                                  "(relative paths are read from the sweep file's folder)")
            label = name or p.stem
            out.append(Recording(label=label, key=_slug(label), path=p, config=config))
            continue
        for k in item:
            if k not in _SCENARIO_KEYS:
                raise _unknown(source, f"{where}: ", str(k), _SCENARIO_KEYS)
        if "seed" in item and "seeds" in item:
            raise ConfigError(f"{source}: {where}: give `seed:` or `seeds:`, not both")
        seeds = _as_list(item.get("seeds", item.get("seed", 0)))
        if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise ConfigError(f"{source}: {where}.seeds must be non-negative integers, got {seeds!r}")
        dur = item.get("duration_s")
        if dur is not None and (isinstance(dur, bool) or not isinstance(dur, (int, float)) or dur <= 0):
            raise ConfigError(f"{source}: {where}.duration_s must be a positive number of seconds, "
                              f"got {dur!r}")
        render = item.get("render")
        if render is not None and not isinstance(render, bool):
            raise ConfigError(f"{source}: {where}.render must be true or false, got {render!r}")
        scenario = str(item["scenario"])
        from tagvio.sim.scenario import SCENARIOS, scenario_path

        if scenario not in SCENARIOS:  # a file: relative to the sweep file
            scenario = str(_path(scenario, base, source, f"{where}.scenario"))
        try:
            scenario_path(scenario)
        except TagvioError as exc:
            raise ConfigError(f"{source}: {where}.scenario: {exc}") from None
        label = name or (Path(scenario).stem + (f"-{dur:g}s" if dur is not None else ""))
        for s in seeds:
            out.append(Recording(label=label, key=_slug(f"{label}-seed{s}"), scenario=scenario, seed=int(s),
                                 duration_s=None if dur is None else float(dur), render=render,
                                 config=config))
    keys = [r.key for r in out]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ConfigError(f"{source}: recordings named alike ({', '.join(dup)}); give each a `name:`")
    return out


def _listed(items: Any, source: str) -> list[tuple[tuple[str, Any], ...]]:
    if items is None:
        return [()]
    if not isinstance(items, list) or not items or not all(isinstance(i, Mapping) for i in items):
        raise ConfigError(f"{source}: 'settings' must be a non-empty list of mappings of dotted keys to "
                          "values, e.g. - {mode: tags+vo, estimator.vo_pixel_sigma_px: 0.5}")
    return [tuple((str(k), v) for k, v in i.items()) for i in items]


def _grid(grid: Any, listed: Any, source: str) -> list[Setting]:
    """The settings: each of ``settings`` (a list of mappings) with each combination of ``grid``."""
    fixed = _listed(listed, source)
    if grid is None:
        return [Setting(i, f) for i, f in enumerate(fixed)]
    if not isinstance(grid, Mapping):
        raise ConfigError(f"{source}: 'grid' must map dotted keys to lists of values, "
                          "e.g. estimator.batch_size: [4, 8]")
    keys = [str(k) for k in grid]
    values = [_as_list(grid[k]) for k in grid]
    for k, v in zip(keys, values):
        if not v:
            raise ConfigError(f"{source}: grid {k!r}: no values; give at least one")
    combos = [f + tuple(zip(keys, combo)) for f in fixed for combo in itertools.product(*values)]
    return [Setting(i, c) for i, c in enumerate(combos)]


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check the sweep file (module doc)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: sweep file not found")
    data = load_yaml(p, error=ConfigError)
    source = str(p)
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: a sweep file is a mapping with `recordings:` and `grid:` "
                          f"(docs/sweep.md), got {type(data).__name__}")
    for k in data:
        if k not in _TOP_KEYS:
            raise _unknown(source, "", str(k), _TOP_KEYS)
    base = p.resolve().parent
    settings = _grid(data.get("grid"), data.get("settings"), source)
    fixed = data.get("set") or {}
    if not isinstance(fixed, Mapping):
        raise ConfigError(f"{source}: 'set' must map dotted keys to values, "
                          "e.g. estimator.pixel_sigma_px: 0.3")
    fixed_items = [f"{k}={yaml_value(v)}" for k, v in fixed.items()]
    base_cfg = _path(data["config"], base, source, "config") if data.get("config") is not None else None
    if base_cfg is not None and not base_cfg.is_file():
        raise ConfigError(f"{source}: config: run configuration {base_cfg} not found")
    retries = data.get("retries", 2)
    if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 10:
        raise ConfigError(f"{source}: 'retries' must be an integer 0..10, got {retries!r}")
    cell_reports = data.get("cell_reports", True)
    if not isinstance(cell_reports, bool):
        raise ConfigError(f"{source}: 'cell_reports' must be true or false, got {cell_reports!r}")
    rpe_delta = data.get("rpe_delta_m", 1.0)
    if isinstance(rpe_delta, bool) or not isinstance(rpe_delta, (int, float)) or not rpe_delta > 0:
        raise ConfigError(f"{source}: 'rpe_delta_m' must be a positive length (m), got {rpe_delta!r}")
    timeout = data.get("cell_timeout_s")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not timeout > 0):
        raise ConfigError(f"{source}: 'cell_timeout_s' must be a positive number of seconds, got {timeout!r}")
    recordings = _recordings(data.get("recordings"), base, source)
    cells = plan(recordings, settings, base_cfg, fixed_items, source)
    # a simulated recording is rendered where one of its cells needs images: a mode with map
    # points, or tags detected in images (frontend.detections: images)
    needs = {c.recording.key for c in cells
             if c.config.mode != "tags" or c.config.frontend.detections == "images"}
    resolved = {r.key: replace(r, render=r.key in needs) if r.render is None else r for r in recordings}
    recordings = list(resolved.values())
    cells = [replace(c, recording=resolved[c.recording.key]) for c in cells]
    return SweepSpec(p, tuple(recordings), tuple(settings), tuple(cells), retries, cell_reports,
                     float(rpe_delta), None if timeout is None else float(timeout), base_cfg,
                     tuple(fixed_items))


def plan(recordings: Sequence[Recording], settings: Sequence[Setting], base_config: Path | None,
         fixed: Sequence[str], source: str) -> list[Cell]:
    """Every cell's run configuration: the recording's (else the sweep's) file, the `set` items,
    then the setting's, each checked as ``tagvio run --config FILE --set ...`` checks them."""
    loaded: dict[Path | None, RunConfig] = {}
    cells = []
    for rec in recordings:
        cfg_path = rec.config or base_config
        if cfg_path not in loaded:
            loaded[cfg_path] = load_run_config(cfg_path) if cfg_path is not None else RunConfig()
        base = loaded[cfg_path].with_settings(list(fixed), option=f"{source}: set")
        for s in settings:
            cells.append(Cell(rec, s, base.with_settings(s.items, option=f"{source}: grid")))
    return cells
