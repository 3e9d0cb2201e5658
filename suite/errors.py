"""The suite's error types and the helpers that word their messages: what is wrong, the bad value, what is allowed."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class SuiteError(Exception):
    """A mistake of the user's (a preset, a command line, a store), worded to be fixed from its message: the CLI shows
    it as one line and exits 2. Any other exception is a bug (of the suite or of a plugin) and keeps its traceback."""


class RegistryError(SuiteError, KeyError):
    """An unknown name: algorithm, parameter, preset, learner, env or executor (the message lists the valid ones)."""

    def __str__(self) -> str:
        return str(self.args[0])


class SpecError(SuiteError, ValueError):
    """A mistake in a preset or on the command line, found before anything runs; one line per mistake."""


class ParameterError(SuiteError, ValueError):
    """A parameter value out of its allowed range; factories raise it so that a preset is rejected before training."""


class OutputError(SuiteError):
    """An output path that cannot be written (no such folder, a file in the way, no permission): names the path and
    why, said before anything is written, so that a mistyped path costs no work and loses nothing."""


class AlgorithmError(RuntimeError):
    """An algorithm's own code failed (its module did not import, or its factory raised): names the module and error."""


def did_you_mean(name: str, options: Iterable[str]) -> str:
    """` Did you mean `x`?` for the closest of `options`, or "" when none is close."""
    close = difflib.get_close_matches(name, list(options), n=1)
    return f" Did you mean `{close[0]}`?" if close else ""


def unknown(kind: str, name: str, options: Iterable[str], listing: str = "Valid") -> RegistryError:
    """The one message for an unknown name: what was asked for, the closest match and every valid choice."""
    options = sorted(options)
    return RegistryError(f"no {kind} `{name}`.{did_you_mean(name, options)} {listing}: {', '.join(options) or '(none)'}.")


def check_range(name: str, value: object, ok: bool, allowed: str) -> None:
    """Raise ParameterError `parameter `name` = value is out of range: it must be <allowed>` unless `ok`."""
    if not ok:
        raise ParameterError(f"parameter `{name}` = {value!r} is out of range: it must be {allowed}")
