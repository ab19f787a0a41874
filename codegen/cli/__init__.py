"""`gen-controller` command line: one module per subcommand (cantools style).

Each subcommand module defines ``add_parser(subparsers)`` (which sets ``func``) and keeps heavy
imports inside its ``run``. Errors the user caused (:class:`~codegen.errors.UserError`) are printed
on one line to stderr with exit code 2 and no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import UserError

# subcommand name -> module in this package; `gen-controller` with no arguments runs "generate"
COMMANDS = {
    "synth": "synth",
    "simulate": "simulate",
    "report": "report",
    "generate": "generate",
    "emit": "emit",
    "check": "check",
    "can-demo": "can_demo",
    "config": "config",
    "robust": "robust",
    "campaign": "campaign",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own code)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gen-controller",
                     description="Two-layer regenerative-suspension controller: LMI synthesis to "
                                 "verified C. Without a subcommand: write the default designs to "
                                 "./generated.")
    from .. import __version__
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    for name, module in COMMANDS.items():
        try:
            mod = importlib.import_module(f"{__name__}.{module}")
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{module}":
                continue  # subcommand not part of this build
            raise
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    if not argv:
        argv = ["generate"]
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"gen-controller: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("gen-controller: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `gen-controller simulate --json | head`: not an error of ours
        import os
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


def add_config_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the built-in parameters")
