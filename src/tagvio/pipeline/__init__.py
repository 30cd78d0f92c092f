"""tagvio.pipeline: the run of ``tagvio run`` and ``tagvio demo`` (source -> frontend -> estimator
-> output files).

``run(path, out_dir, config)`` runs the estimator on an EuRoC folder or a bag and writes the files
of CONVENTIONS.md "What tagvio run writes"; ``RunConfig``/``load_run_config`` are its validated
configuration (docs/config.md); ``run_demo`` (in :mod:`tagvio.pipeline.demo`) simulates, runs and
reports.
"""

from typing import TYPE_CHECKING

from tagvio._lazy import lazy_exports

if TYPE_CHECKING:  # the names for type checkers; at run time each is imported on first use
    from tagvio.pipeline.config import RunConfig, load_run_config
    from tagvio.pipeline.runner import RunResult, run

_EXPORTS = {
    "RunConfig": "config",
    "load_run_config": "config",
    "RunResult": "runner",
    "run": "runner",
}

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

__all__ = ["RunConfig", "RunResult", "load_run_config", "run"]
