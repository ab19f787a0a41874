"""Error types with one-line messages.

Every error the user can cause (bad config, bad option, infeasible design, malformed frame) is a
subclass of :class:`UserError`. The CLI prints ``str(err)`` on one line and exits 2; anything else is
a bug and keeps its traceback. A value echoed in a message is shown by :func:`show`: at most
:data:`SHOW_CHARS` characters, so a 2 MB string or a 5000-digit number stays one readable line.
"""

from __future__ import annotations

import reprlib

SHOW_CHARS = 200  # longest echo of a user's value in a message, in characters (a long path fits)

_repr = reprlib.Repr()
_repr.maxstring = SHOW_CHARS
_repr.maxother = SHOW_CHARS
_repr.maxlong = 60
_repr.maxlevel = 2
for _attr in ("maxdict", "maxlist", "maxtuple", "maxset", "maxfrozenset", "maxdeque", "maxarray"):
    setattr(_repr, _attr, 4)


def show(value: object) -> str:
    """``repr(value)`` cut to about :data:`SHOW_CHARS` characters ("..." marks the cut); safe on
    deeply nested or huge values (never recurses more than two levels)."""
    try:
        text = _repr.repr(value)
    except Exception:  # a hostile object whose repr fails: name its type instead
        text = f"<{type(value).__name__}>"
    text = text.replace("\n", "\\n").replace("\r", "\\r")
    if len(text) > SHOW_CHARS + 5:
        text = text[:SHOW_CHARS] + "..."  # reprlib's cut of a long str or number is already shorter
    return text


class UserError(Exception):
    """An error caused by the user's input; reported in one line, exit code 2."""

    exit_code = 2

    def __str__(self) -> str:  # one line, always
        return " ".join(str(a) for a in self.args).replace("\r", " ").replace("\n", " ")


class ConfigError(UserError):
    """A configuration field or option has a value outside what is allowed.

    The message is ``field = value: allowed``; ``value`` is echoed with :func:`show` (cut to
    :data:`SHOW_CHARS` characters).
    """

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {show(value)}: {allowed}")


class InfeasibleDesign(UserError):
    """The LMI problem has no solution (or the solver could not find one)."""

    def __init__(self, message: str, result: object = None):
        self.result = result
        super().__init__(message)


class VerificationError(UserError):
    """A design or discretization failed its a-posteriori check."""
