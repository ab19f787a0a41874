"""`gen-controller config show|schema`: the effective configuration as TOML, its JSON Schema.

``config show [--config F]`` prints every section with the defaults filled in and each field's
unit and range as a comment; the output loads back into the same parameters (same digest).
``config schema`` prints the JSON Schema (draft 2020-12) of a config file, generated from the
field metadata the loader validates with.
"""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import add_json_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the effective configuration (TOML) or its JSON Schema",
                       description="Print the effective configuration or the schema of a config file.")
    p.set_defaults(func=lambda args: p.error("choose `config show` or `config schema`"))
    cmds = p.add_subparsers(dest="config_command", parser_class=type(p))
    show = cmds.add_parser("show", help="the effective configuration as TOML (defaults filled in, units as comments)")
    add_config_argument(show)
    add_json_argument(show)
    show.set_defaults(func=run_show)
    schema = cmds.add_parser("schema", help="JSON Schema (draft 2020-12) of a config file")
    add_json_argument(schema)
    schema.set_defaults(func=run_schema)


def run_show(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..config_schema import to_toml
    from .output import Run

    run = Run("config show", args.json)
    with run.phase("load"):
        prm = P.load(args.config)
    text = to_toml(prm, args.config)
    run.finish({"config_file": args.config, "params_sha256": prm.digest(), "config": prm.to_dict(),
                "toml": text}, text.rstrip("\n"))
    return 0


def run_schema(args: argparse.Namespace) -> int:
    from ..config_schema import json_schema
    from .output import Run, dumps

    run = Run("config schema", args.json)
    schema = json_schema()
    run.finish({"schema": schema}, dumps(schema))
    return 0
