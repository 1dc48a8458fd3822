"""docs/cli.md, generated from the typer commands themselves so that it stays true."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

INTRO = """# The `avg` command line

Generated from the commands (`make schema`); a test fails when it drifts from the code.
Every command prints one JSON object on stdout with `--json`, shows rich progress on stderr
for long work, exits 0 on success, 2 on bad input (one line saying what is wrong and which flag
fixes it), 1 on a runtime fault, 3 for something not built, and 130 on Ctrl-C after saving
what was finished. `avg --debug COMMAND ...` shows the traceback of an error.

A full disk (or quota) exits 5 with one line: the folder that filled, what is safe and what
re-running does, e.g. `error: no space left on device writing datasets/mine/raw/audio (64 of
960 takes are saved); free space and run the same command again: it resumes`. Nothing is left
half-written: every file is written to a temp file and renamed. `record` resumes; `train-audio`
and `train-grounding` continue from the last epoch's checkpoint with `--resume`; `export`,
`eval-offline` and `calibrate` start over (the data set, its recordings and models untouched).

Global options: `--debug`, `--version`, `--help`.
"""

EXAMPLES: dict[str, list[str]] = {
    "init": ["avg init datasets/mine --from datasets/paper"],
    "record": [
        "avg record -d datasets/mine --object hawthorn --action shake --takes 5",
        "avg record -d datasets/mine --all                    # 960 clips for the paper protocol",
        "avg record -d datasets/mine --scene 3 --count 20",
        "avg record -d datasets/mine --scene 3 --split train --driver-opt render=random",
        "avg record -d datasets/mine --all --driver-opt preset=clean --json",
        "avg record -d datasets/mine --object black_beans --new-object --takes 5",
    ],
    "build-dataset": [
        "avg build-dataset -d datasets/mine",
        "avg build-dataset -d datasets/ramp --import-audio ../shared/data/ramp-granular "
        "--pattern '{object}_{take}.wav' --action shake",
        "avg build-dataset -d datasets/lab --import-annotations labelled/annotations.json "
        "--images labelled/images",
    ],
    "train-audio": [
        "avg train-audio -d datasets/mine                      # our best recipe",
        "avg train-audio -d datasets/mine --recipe paper --seed 1",
        "avg train-audio -d datasets/ramp --folds 4 --window 1.0 --json",
        "torchrun --nproc-per-node 2 -m avgcli train-audio -d datasets/mine",
        "avg train-audio -d datasets/mine --init-from datasets/mine/models/audio-best-0",
        "avg train-audio -d datasets/mine --hold-out hawthorn --out audio-without-hawthorn",
    ],
    "train-grounding": [
        "avg train-grounding -d datasets/mine",
        "avg train-grounding -d datasets/mine --epochs 4 --resume --json",
        "avg train-grounding -d datasets/lab --init-from datasets/demo/models/grounding-w0.125-s0",
    ],
    "eval-offline": [
        "avg eval-offline -d datasets/mine                     # Table I + Table III, one report",
        "avg eval-offline -d datasets/mine --audio-only",
        "avg eval-offline -d datasets/mine --grounding-only",
        "avg eval-offline -d datasets/mine --scene 3 --json",
        "avg eval-offline -d datasets/mine --audio-only --hold-out hawthorn "
        "--model audio-without-hawthorn --json",
    ],
    "export": [
        "avg export -d datasets/lab --format coco --out export/lab --prelabel",
        "avg export -d datasets/mine --format coco --out export/test --split test --json",
        "avg export -d datasets/lab --out export/first --prelabel --select 50",
    ],
    "run-task": [
        'avg run-task "Find the bottle with the hawthorn, put it in the left bowl" -d datasets/x',
        "avg run-task -d datasets/mine --scene 1 --episodes 20 --json",
        "avg run-task -d datasets/mine --scene 2 --episodes 50 --compare",
    ],
    "drivers": ["avg drivers", "avg drivers --json"],
}


def cli_doc_text() -> str:
    from avgcli.cli.main import app

    root = typer.main.get_command(app)
    parts = [INTRO]
    for name, cmd in root.commands.items():  # type: ignore[attr-defined]
        parts.append(f"\n## `avg {name}`\n")
        parts.append((cmd.help or "").strip().replace("\n\n", "\n\n") + "\n")
        parts.append("| argument / option | meaning | default |\n|---|---|---|")
        for p in cmd.params:
            opts = (
                ", ".join(f"`{o}`" for o in p.opts)
                if p.param_type_name == "option"
                else (f"`{p.name.upper()}`")
            )
            if callable(p.default):  # a default worked out at run time says what it is
                shown = getattr(p, "show_default", None)
                default = f"{shown}" if isinstance(shown, str) else ""
            else:
                default = "" if p.default in (None, False, [], ()) else f"`{p.default}`"
            text = (getattr(p, "help", None) or "").replace("|", "\\|")
            parts.append(f"| {opts} | {text} | {default} |")
        ex = EXAMPLES.get(name)
        if ex:
            parts.append("\nExamples:\n\n```bash\n" + "\n".join(ex) + "\n```")
    return "\n".join(parts) + "\n"


CLI_DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def main() -> int:
    """``make schema``: the data layer's generated files (:mod:`avgcli.manifest.export`), then
    docs/cli.md from the commands."""
    from avgcli.fsio import atomic_write_text
    from avgcli.manifest import export

    export.main()
    atomic_write_text(CLI_DOC_PATH, cli_doc_text())
    print(f"wrote {CLI_DOC_PATH.relative_to(export.REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
