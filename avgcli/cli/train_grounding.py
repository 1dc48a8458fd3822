"""``avg train-grounding``: not built yet (see the project's issues)."""

from __future__ import annotations

import typer

from avgcli.cli.common import fail


def command(ctx: typer.Context) -> None:
    """Not built yet in this version: exits with code 3."""
    fail("`avg train-grounding` is not built yet in this version of avg", 3)
