"""``avg drivers``: list the installed drivers."""

from __future__ import annotations

from rich.table import Table

from avgcli.cli.common import JsonOpt, handle_errors, out, print_json
from avgcli.drivers.registry import available, load_class


def command(json_: JsonOpt = False) -> None:
    """List the drivers avg can use (built in, or registered under `avgcli.drivers`)."""
    with handle_errors():
        rows = []
        for info in sorted(available().values(), key=lambda i: i.name):
            try:
                desc = load_class(info.name).description
                ok = True
            except Exception as e:  # a broken plugin must not hide the others
                desc, ok = f"failed to load: {e}", False
            rows.append(
                {
                    "name": info.name,
                    "target": info.target,
                    "source": info.source,
                    "loads": ok,
                    "description": desc,
                }
            )
        if json_:
            print_json({"drivers": rows})
            return
        table = Table("driver", "from", "target", "description")
        for r in rows:
            table.add_row(*(str(r[k]) for k in ("name", "source", "target", "description")))
        out.print(table)
