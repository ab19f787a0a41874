"""Error types with one-line messages.

Every error the user can cause (bad config, bad option, infeasible design, malformed frame) is a
subclass of :class:`UserError`. The CLI prints ``str(err)`` on one line and exits 2; anything else is
a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """An error caused by the user's input; reported in one line, exit code 2."""

    exit_code = 2

    def __str__(self) -> str:  # one line, always
        return " ".join(str(a) for a in self.args).replace("\n", " ")


class ConfigError(UserError):
    """A configuration field or option has a value outside what is allowed."""

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r}: {allowed}")


class InfeasibleDesign(UserError):
    """The LMI problem has no solution (or the solver could not find one)."""

    def __init__(self, message: str, result: object = None):
        self.result = result
        super().__init__(message)


class VerificationError(UserError):
    """A design or discretization failed its a-posteriori check."""
