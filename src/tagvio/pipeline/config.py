"""The run configuration: one YAML file, validated by one schema, composed of one section per component.

A run configuration (``tagvio run --config FILE``) has these top-level keys, each optional::

    mode: tags                 # which measurements drive the estimator; see RUN_MODES
    cameras: [cam0, cam1]      # cameras to use (default: every calibrated camera of the source)
    full_batch: false          # solve all states at once instead of the moving horizon
    source: {...}              # SourceConfig: calibration files, tag map, bag topics, stereo sync
    frontend: {...}            # FrontendConfig: tag detections, the detector, the visual frontend
    estimator: {...}           # the estimator's EstimatorConfig
    evaluation: {...}          # EvaluationConfig: how ATE against ground truth is computed
    output: {...}              # OutputConfig: how often the static parameters are rewritten

Every section is a frozen dataclass of :func:`~tagvio.schema.setting` fields, read, checked,
echoed and documented by :mod:`tagvio.schema` (``docs/config.md``'s tables are generated from
them: ``tagvio config --docs``). Unknown keys, wrong types and out-of-range values raise
:class:`~tagvio.errors.ConfigError` naming the file and the dotted key. Relative paths in a file
are resolved against the file's folder. Dotted overrides (``tagvio run --set
estimator.batch_size=16``) go through the same checks (:meth:`RunConfig.with_settings`). There are
no global parameter objects: a :class:`RunConfig` is built once and passed down.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tagvio import schema
from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.evaluation.evaluate import EvaluationConfig
from tagvio.io.yamlio import load_yaml
from tagvio.pipeline.config_sections import (
    DETECTION_SOURCES,
    RUN_MODES,
    FrontendConfig,
    OutputConfig,
    SourceConfig,
    TopicsConfig,
    check_cameras,
    check_mode,
    parse_topics,
)
from tagvio.schema import Context, setting

__all__ = [
    "DETECTION_SOURCES",
    "RUN_MODES",
    "EvaluationConfig",
    "FrontendConfig",
    "OutputConfig",
    "RunConfig",
    "SourceConfig",
    "TopicsConfig",
    "load_run_config",
    "parse_topics",
    "wants_matching_process",
]


def _mode(value: Any, ctx: Context, key: str) -> str:
    return check_mode(value, ctx.source)


def _cameras(value: Any, ctx: Context, key: str) -> tuple[str, ...] | None:
    return None if value is None else check_cameras(value, ctx.source)


@dataclass(frozen=True)
class RunConfig:
    """Everything ``tagvio run`` needs besides the input path and the output folder.

    ``estimate_all_extrinsics``: estimate T_b_c of every camera used (``--estimate-extrinsics``,
    or ``estimator.estimate_extrinsics: all``); resolved by :meth:`estimator_for`.
    """

    mode: str = setting("tags", parse=_mode, kind="`tags`, `tags+vo`, `vo`", doc=
        "which measurements drive the estimator: `tags` (IMU + AprilTag corners), `tags+vo` (tags and "
        "map points of the visual odometry, tightly coupled), `vo` (map points; tags only to start, or "
        "a start from stillness with `init_without_tags`). Any other value is an error that lists the "
        "accepted modes. See [vo.md](vo.md).")
    cameras: tuple[str, ...] | None = setting(None, parse=_cameras, kind="list of names",
                                              shown_default="all calibrated", doc=
        "the cameras to use, e.g. `[cam0]` for a monocular run on a stereo recording. A name without "
        "calibration is an error naming the camera and where its calibration was looked for.")
    full_batch: bool = setting(False, doc=
        "ConFusion's batch mode: the moving horizon estimator runs first (it initializes and builds "
        "the problem), then every state and static parameter is optimized at once. "
        "`trajectory_online.tum` stays empty.")
    source: SourceConfig = setting(default_factory=SourceConfig, doc=
        "where the data and its calibration come from, and the rules on its tag detections.")
    frontend: FrontendConfig = setting(default_factory=FrontendConfig, doc=
        "where tag detections come from, the AprilTag detector and its search, the visual frontend, "
        "and where the measuring side runs.")
    estimator: EstimatorConfig = setting(default_factory=EstimatorConfig, doc=
        "the moving horizon estimator and the full batch. `estimate_extrinsics` also accepts `all` "
        "(or `true`): every camera of the run.")
    estimate_all_extrinsics: bool = setting(False, key=False)
    evaluation: EvaluationConfig = setting(default_factory=EvaluationConfig, doc=
        "where the input has ground truth (EuRoC `state_groundtruth_estimate0`, a bag's ground-truth "
        "topic), `summary.json` holds the ATE of `trajectory.tum` and of `trajectory_online.tum` "
        "(`tagvio.evaluation`, numbers as evo computes them).")
    output: OutputConfig = setting(default_factory=OutputConfig, doc=
        "how often the run's static outputs are rewritten, and what else is computed for them.")
    origin: str = setting("<defaults>", key=False, compare=False)  # the file it came from, for messages

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, source: str = "<config>",
                  base_dir: Path | None = None) -> RunConfig:
        """Validate a parsed YAML mapping; ``source`` names the file in error messages."""
        data: Any = d if d is not None else {}
        all_ext = False
        if isinstance(data, Mapping) and isinstance(data.get("estimator"), Mapping):
            est = dict(data["estimator"])
            ext = est.get("estimate_extrinsics")
            all_ext = ext is True or ext == "all"
            if all_ext or ext is False:
                del est["estimate_extrinsics"]
            data = {**data, "estimator": est}
        cfg = schema.parse(cls, data, Context(source, base_dir))
        return replace(cfg, estimate_all_extrinsics=all_ext, origin=source)

    def to_dict(self) -> dict[str, Any]:
        """A plain mapping (YAML/JSON-ready) that :meth:`from_dict` reads back to an equal config."""
        d = schema.to_dict(self)
        if self.estimate_all_extrinsics:
            d["estimator"]["estimate_extrinsics"] = "all"
        return d

    def with_settings(self, items: Sequence[str], option: str = "--set") -> RunConfig:
        """The configuration with dotted ``KEY=VALUE`` overrides (``estimator.batch_size=16``,
        ``frontend.visual.klt.levels=4``; VALUE is YAML) applied in turn, each checked as a file's
        key is (errors name ``--set KEY=VALUE``)."""
        out = schema.apply_overrides(self, items, option,
                                     reparse=lambda d, ctx: RunConfig.from_dict(d, source=ctx.source),
                                     dump=RunConfig.to_dict)
        return replace(out, origin=self.origin)

    def with_overrides(
        self,
        *,
        mode: str | None = None,
        cameras: Sequence[str] | None = None,
        batch_size: int | None = None,
        estimate_extrinsics: bool | None = None,
        full_batch: bool | None = None,
        tag_map: Path | None = None,
        calibration: Path | None = None,
        imu_calibration: Path | None = None,
        topics: TopicsConfig | None = None,
    ) -> RunConfig:
        """The configuration with command-line options applied on top (None: keep the file's)."""
        cfg = self
        if mode is not None:
            cfg = replace(cfg, mode=check_mode(mode, "--mode"))
        if cameras is not None:
            cfg = replace(cfg, cameras=check_cameras(list(cameras), "--cameras"))
        if batch_size is not None:
            cfg = replace(cfg, estimator=EstimatorConfig.from_dict(
                {**cfg.estimator.to_dict(), "batch_size": batch_size}, "--batch-size"))
        if estimate_extrinsics:
            cfg = replace(cfg, estimate_all_extrinsics=True,
                          estimator=replace(cfg.estimator, estimate_extrinsics=()))
        if full_batch is not None:
            cfg = replace(cfg, full_batch=bool(full_batch))
        src = cfg.source
        if tag_map is not None:
            src = replace(src, tag_map=Path(tag_map))
        if calibration is not None:
            src = replace(src, calibration=Path(calibration))
        if imu_calibration is not None:
            src = replace(src, imu_calibration=Path(imu_calibration))
        if topics is not None and not topics.empty:
            src = replace(src, topics=topics)
        return replace(cfg, source=src)

    def estimator_for(self, camera_names: Sequence[str]) -> EstimatorConfig:
        """The estimator configuration for a run on ``camera_names`` (resolves "all extrinsics")."""
        if not self.estimate_all_extrinsics:
            return self.estimator
        return replace(self.estimator, estimate_extrinsics=tuple(camera_names))


def wants_matching_process(config: RunConfig) -> bool:
    """Whether a run of ``config`` puts its matching side in a process of its own for certain
    (a visual odometry mode, threaded, ``matching: process``, not the full batch): a command may
    start that process ahead (:class:`~tagvio.pipeline.child.StartedChild`). ``tags``
    mode's process depends on the input (detections from images) and is started by the run."""
    fc = config.frontend
    return config.mode != "tags" and fc.threaded and fc.matching == "process" and not config.full_batch


def load_run_config(path: str | Path) -> RunConfig:
    """Read and validate a run configuration file (YAML)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: run configuration file not found")
    data = load_yaml(p, error=ConfigError)  # names file and line; rejects repeated keys
    if data is not None and not isinstance(data, Mapping):
        raise ConfigError(f"{p}: a run configuration is a mapping of keys, got {type(data).__name__}")
    return RunConfig.from_dict(data, source=str(p), base_dir=p.parent)
