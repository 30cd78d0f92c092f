"""``tagvio config``: the run configuration's reference, and the configuration a run would use."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

EPILOG = """\
examples:
  tagvio config --show --config run.yaml --set estimator.batch_size=16
  tagvio config --docs                          # every key: type, default, meaning (Markdown)
  tagvio config --docs --write docs/config.md   # refresh the reference tables of docs/config.md
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "config",
        help="show the effective run configuration, or the reference of every key",
        description="Print the run configuration that `tagvio run` would use (--show: the file with "
                    "--set overrides applied, every key with its value), or the reference of every "
                    "key generated from the schema (--docs).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--show", action="store_true", help="print the effective configuration (YAML)")
    what.add_argument("--docs", action="store_true", help="print the reference of every key (Markdown)")
    p.add_argument("--config", type=Path, metavar="FILE", help="run configuration (YAML) for --show")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="dotted override for --show, e.g. estimator.batch_size=16 (repeatable)")
    p.add_argument("--write", type=Path, metavar="MD",
                   help="with --docs: replace the generated section of this Markdown file (no printing)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import yaml

    from tagvio.errors import ConfigError
    from tagvio.pipeline.config import RunConfig, load_run_config
    from tagvio.pipeline.config_docs import reference, with_reference

    if args.docs:
        if args.write is None:
            print(reference(), end="")
            return 0
        try:
            text = args.write.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{args.write}: cannot read ({exc.strerror or exc})") from None
        args.write.write_text(with_reference(text, str(args.write)), encoding="utf-8")
        print(f"tagvio config: wrote the reference into {args.write}")
        return 0
    cfg = load_run_config(args.config) if args.config is not None else RunConfig()
    cfg = cfg.with_settings(args.settings)
    print(yaml.safe_dump(cfg.to_dict(), sort_keys=False, default_flow_style=None), end="")
    return 0
