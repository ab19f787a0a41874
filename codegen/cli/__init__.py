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
    "can-node": "can_node",
    "config": "config",
    "robust": "robust",
    "campaign": "campaign",
    "fmu": "fmu",
    "pareto": "pareto",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own code)
        import re

        from ..errors import SHOW_CHARS
        # argparse echoes a value whole ("invalid choice: 'xxx...'"): cut each quoted one, then the line
        message = re.sub(r"'([^'\n]{%d})[^'\n]+'" % SHOW_CHARS, r"'\1...'", message)
        message = " ".join(message.split())
        if len(message) > 400:
            message = message[:400] + "..."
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


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like Ctrl-C's KeyboardInterrupt so that the same clean-up runs
    (temporary files removed, outputs left old or new); ``signum`` gives the exit code 128 + n."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_interrupted(signum, frame):  # noqa: ARG001 (signal handler signature)
    raise Interrupted(signum)


def _quiet_exit(signum, frame):  # noqa: ARG001
    """After main returned: a signal during interpreter shutdown (threads joined, atexit) ends the
    process at once with 128 + n, instead of an 'Exception ignored' traceback."""
    import os
    os._exit(128 + signum)


def _install(handler) -> None:
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        return  # main() called from a thread (tests): leave the process's handlers alone
    names = ("SIGTERM", "SIGHUP", "SIGINT") if handler is _quiet_exit else ("SIGTERM", "SIGHUP")
    for name in names:
        if hasattr(signal, name) and signal.getsignal(getattr(signal, name)) is not signal.SIG_IGN:
            signal.signal(getattr(signal, name), handler)  # an ignored signal (nohup, `&`) stays ignored


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; return the exit code (0 ok, 1 a check failed, 2 a user error,
    128 + n a signal: 130 SIGINT, 143 SIGTERM, 129 SIGHUP)."""
    import signal
    standalone = argv is None  # the console script or `python -m codegen`: the process is ours
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    if not argv:
        argv = ["generate"]
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    _install(_raise_interrupted)
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"gen-controller: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else int(signal.SIGINT)
        print(f"gen-controller: interrupted by {signal.Signals(signum).name}", file=sys.stderr)
        return 128 + signum
    except BrokenPipeError:  # e.g. `gen-controller simulate --json | head`: not an error of ours
        import os
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    finally:
        if standalone:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            _install(_quiet_exit)
        else:  # called as a function (tests, scripts): give the caller its handlers back
            import threading
            if threading.current_thread() is threading.main_thread():
                for s, h in previous.items():
                    signal.signal(s, h if h is not None else signal.SIG_DFL)


def add_config_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the built-in parameters")
