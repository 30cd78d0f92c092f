"""The ``tagvio`` command: one sub-command per module of this package."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from tagvio import __version__
from tagvio.errors import TagvioError
from tagvio.threads import limit_blas_threads

# Each module defines ``register(subparsers)``, which adds its parser and sets ``func`` (a callable
# taking the parsed namespace and returning an exit code).
_COMMANDS = ("demo", "run", "simulate", "evaluate", "report", "view", "inspect", "import_cmd", "config_cmd",
             "calibrate", "sweep")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tagvio",
        description="Visual-inertial state estimation with AprilTags (moving horizon estimator).",
    )
    parser.add_argument("--version", action="version", version=f"tagvio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        try:
            module = importlib.import_module(f"tagvio.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"tagvio.cli.{name}":
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        limit_blas_threads()  # one BLAS thread per process unless the environment sets one
        return int(args.func(args))
    except TagvioError as exc:
        print(f"tagvio {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"tagvio {args.command}: interrupted; outputs written so far are kept", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`tagvio evaluate ... | head`): stop quietly
        _silence_stdout()
        return 141  # 128 + SIGPIPE, what a shell reports for a program ended by a closed pipe


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush of the closed pipe raises
    nothing more (Python's documented way to leave after a BrokenPipeError)."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
