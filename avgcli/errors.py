"""Errors that the CLI turns into one clear line and an exit code (never a traceback)."""

from __future__ import annotations


class AvgError(Exception):
    """Base of every error avg reports to the user. ``exit_code`` is what the CLI returns."""

    exit_code = 1


class UsageError(AvgError):
    """Bad input from the user: a flag, a file, a manifest. Exit code 2."""

    exit_code = 2


class ManifestError(UsageError):
    """A manifest that is missing, unreadable or invalid."""


class NotBuiltError(AvgError):
    """A command or feature that this version does not provide yet."""

    exit_code = 3


class QualityError(AvgError):
    """A step finished but its result is far below what it should reach (a collapsed
    training run): the output is kept for inspection, not used. Exit code 4."""

    exit_code = 4


def closest(name: str, choices: list[str]) -> str | None:
    """The choice most similar to ``name`` (for 'did you mean ...?'), or None."""
    import difflib

    hits = difflib.get_close_matches(name, choices, n=1, cutoff=0.4)
    return hits[0] if hits else None


def unknown(what: str, name: str, choices: list[str], flag: str) -> UsageError:
    """A UsageError for an unknown name, with the closest valid one and the flag to fix."""
    hint = closest(name, choices)
    tail = f"did you mean {hint!r}?" if hint else f"choose one of: {', '.join(choices)}"
    return UsageError(f"unknown {what} {name!r} for {flag}; {tail}")
