"""Shared option definitions of the subcommands: enumerations as argparse ``choices``, ``--json``.

Every enumeration is taken from the module that defines it (``codegen.plant.SCHEMES``,
``codegen.emit.PRECISIONS``, ...) or from the config field's metadata in ``codegen.params`` when
the option overrides a config field. Those modules import numpy, scipy or cvxpy, so
:class:`Choices` imports its module only when argparse first looks at the choices (checking a given
value, or printing help): ``gen-controller config show`` does not pay for cvxpy.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence


class Choices(Sequence):
    """The allowed values of an option, read from their source on first use.

    ``source``: ``"module:ATTR"`` (a tuple defined in that module) or ``"params:section.field"``
    (the ``choices`` of a config field's metadata). ``exclude``: values of the source that this
    option does not accept.
    """

    def __init__(self, source: str, exclude: tuple[str, ...] = ()):
        self._source, self._exclude = source, exclude
        self._values: tuple[str, ...] | None = None

    def _load(self) -> tuple[str, ...]:
        if self._values is None:
            kind, _, name = self._source.partition(":")
            values = field_choices(name) if kind == "params" else getattr(importlib.import_module(kind), name)
            self._values = tuple(v for v in values if v not in self._exclude)
        return self._values

    def __getitem__(self, i):
        return self._load()[i]

    def __len__(self) -> int:
        return len(self._load())

    def __contains__(self, value) -> bool:
        return value in self._load()

    def __repr__(self) -> str:
        return f"Choices({self._source!r})"


def field_choices(path: str) -> tuple[str, ...]:
    """The choices of a config field from its metadata, e.g. ``field_choices("design.mode")``."""
    import dataclasses

    from .. import params as P

    cls = P.Params
    *sections, name = path.split(".")
    for sec in sections:
        cls = type(getattr(cls(), sec))
    return tuple({f.name: f.metadata for f in dataclasses.fields(cls)}[name]["choices"])


# the enumerations of the command line, each from its single source
SCHEMES = Choices("codegen.plant:SCHEMES")
SIM_SCHEMES = Choices("codegen.simulate:SCHEME_CHOICES")      # S1-S3 and the passive references
MODES = Choices("codegen.synthesis.design:MODES")
RENDER_MODES = Choices("codegen.synthesis.design:MODES", exclude=("printed",))  # printed: infeasible by construction
SOLVERS = Choices("params:design.solver")                     # the solvers codegen.synthesis.lmi accepts
METHODS = Choices("codegen.discretize:METHODS")
ISO_CLASSES = Choices("codegen.road:ISO_CLASSES")
PRECISIONS = Choices("codegen.emit:PRECISIONS")
TARGETS = Choices("codegen.emit:TARGETS")
REALIZATIONS = Choices("codegen.realize:FORMS")
ROADS = Choices("codegen.road:KINDS")
DEMO_ROADS = Choices("codegen.road:KINDS", exclude=("step", "sweep"))  # the CAN demo's scenarios

SOLVER_HELP = ("LMI solver, one of %(choices)s (default: design.solver, built in clarabel). "
               "scs is a first-order solver: at its default accuracy its solutions fail the "
               "a-posteriori verification (verified norm above gamma) for S2 and S3 in every mode "
               "and for S1 in paper mode; use clarabel")


def add_choice(p: argparse.ArgumentParser, flag: str, choices: Choices, help: str, *,
               default=None, required: bool = False, metavar: str | None = None, dest: str | None = None) -> None:
    """An enumeration option; ``help`` may use ``%(choices)s`` and ``%(default)s``.

    The explicit metavar keeps argparse from reading the choices while the parser is built.
    """
    kw = {"dest": dest} if dest else {}
    p.add_argument(flag, choices=choices, type=_checked(choices), default=default, required=required,
                   metavar=metavar or flag.lstrip("-").split("-")[0].upper(), help=help, **kw)


def shown(value: str, limit: int = 60) -> str:
    """``repr(value)``, shortened past ``limit`` characters: an error message stays one short line."""
    r = repr(value)
    return r if len(r) <= limit else f"{r[:limit - 20]}...' ({len(value)} characters)"


def _checked(choices: Choices):
    """argparse ``type`` that refuses a value outside ``choices`` with a bounded message (argparse's
    own "invalid choice" would echo a value of any length)."""
    def check(text: str) -> str:
        if text not in choices:
            raise argparse.ArgumentTypeError(f"invalid choice: {shown(text)} (choose from "
                                             f"{', '.join(map(repr, choices))})")
        return text
    check.__name__ = "choice"
    return check


def add_json_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout: the result, the files written with their "
                        "sha256, warnings and timings (human output otherwise)")


def add_cluster_arguments(p: argparse.ArgumentParser, tasks: str) -> None:
    """``--workers N`` (LocalCluster processes, default 1: in process) and ``--scheduler ADDRESS``
    (an existing dask scheduler) for the dask tasks described by ``tasks``."""
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help=f"dask.distributed LocalCluster worker processes for {tasks} "
                        "(default: 1, in process)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="tcp://host:8786 of an existing dask scheduler to run the tasks on instead "
                        "(its workers need this codegen)")


def check_cluster_arguments(args: argparse.Namespace) -> None:
    """Refuse a ``--workers`` outside [1, 64] and an unreachable ``--scheduler`` (fail fast, before
    minutes of designs)."""
    from ..errors import ConfigError
    if isinstance(args.workers, bool) or not 1 <= args.workers <= 64:
        raise ConfigError("--workers", args.workers, "allowed an integer in [1, 64]")
    if args.scheduler is not None:
        from ..campaign import connect
        connect(args.scheduler).close()


def add_supply_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--supply-aware", action="store_true",
                   help="design with the supply voltage as a constraint (design.supply.enabled = true: "
                        "RMS winding voltage and force on the design road design.supply.iso_class/"
                        "speed_kmh; docs/design-notes.md#supply-aware-design)")


def with_supply(prm, args: argparse.Namespace):
    """``prm`` with ``design.supply.enabled`` set when ``--supply-aware`` was given."""
    if not getattr(args, "supply_aware", False):
        return prm
    from dataclasses import replace

    from ..params import override
    return override(prm, "design", supply=replace(prm.design.supply, enabled=True))
