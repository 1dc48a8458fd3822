"""``avg run-task``: carry out an instruction in the closed loop on a driver, live."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from avgcli.cli.common import (
    DatasetOpt,
    DriverOpt,
    DriverOptsOpt,
    JsonOpt,
    SeedOpt,
    console,
    handle_errors,
    out,
    pin_threads,
    print_json,
)
from avgcli.drivers.registry import parse_options
from avgcli.pipeline.run_task import RunTaskConfig, RunTaskResult, run_task

PAPER_ONLINE = (
    "paper, online: audio-visual OTSR 45.4 % / 41.2 % (scenes 1 / 2), no-audio 24.7 % / 22.3 %"
)


def _table(result: RunTaskResult) -> Table:
    table = Table("policy", "episodes", "OTSR", "sound actions / task", title="run-task")
    for r in result.reports:
        table.add_row(r.policy, str(len(r.episodes)), f"{r.otsr:.1%}", f"{r.actions_per_task:.2f}")
    return table


def add_to_report(folder: Path, result: RunTaskResult, scene: int | None) -> Path:
    """Append the online comparison (OTSR, sound actions per task) to a report folder."""
    from avgcli.report import Report, markdown_table

    rep = Report(folder)
    title = f"Online: scene {scene}" if scene is not None else "Online"
    rows = [
        [r.policy, len(r.episodes), f"{r.otsr:.1%}", f"{r.actions_per_task:.2f}"]
        for r in result.reports
    ]
    md = markdown_table(["policy", "episodes", "OTSR", "sound actions / task"], rows)
    rep.add_section(title, md + f"\n\n{PAPER_ONLINE}. Trace: `{result.trace}`.")
    key = f"online.scene{scene}" if scene is not None else "online.any"
    rep.set(key, [r.to_json(result.trace) for r in result.reports])
    return rep.write()


def command(
    instruction: Annotated[str | None, typer.Argument(help="The instruction, in quotes.")] = None,
    dataset: DatasetOpt = Path("datasets/paper"),
    scene: Annotated[
        int | None, typer.Option("--scene", help="Scene type for a fresh scene.")
    ] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", "-k", help="Draw K instructions on fresh scenes.")
    ] = None,
    policy: Annotated[
        str, typer.Option("--policy", help="audio-visual (paper), no-audio (baseline) or active.")
    ] = "audio-visual",
    compare: Annotated[
        bool, typer.Option("--compare", help="Run all three policies on the same episodes.")
    ] = False,
    audio_model: Annotated[
        Path | None, typer.Option("--audio-model", help="Audio model folder.")
    ] = None,
    grounding_model: Annotated[
        Path | None, typer.Option("--grounding-model", help="Grounding model folder.")
    ] = None,
    threshold: Annotated[
        float | None, typer.Option("--threshold", help="Active policy: stop at this posterior.")
    ] = None,
    report: Annotated[
        Path | None,
        typer.Option("--report", help="Add the results as a section of this report folder."),
    ] = None,
    trace: Annotated[
        Path | None, typer.Option("--trace", help="Trace folder (default: dataset/traces/...).")
    ] = None,
    driver: DriverOpt = None,
    driver_opt: DriverOptsOpt = None,
    seed: SeedOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Capture, ground, then pick, listen (yaw, roll, pitch, shake), and place or put back.

    Every step is shown and saved as a trace (JSON lines + clips). A driver fault or Ctrl-C
    puts the bottle back, saves the trace and exits non-zero.
    """
    with handle_errors():
        pin_threads()
        cfg = RunTaskConfig(
            instruction=instruction,
            dataset=dataset,
            scene=scene,
            episodes=episodes,
            policy=policy,
            compare=compare,
            seed=seed,
            driver=driver,
            driver_options=parse_options(list(driver_opt or [])),
            audio_model=audio_model,
            grounding_model=grounding_model,
            threshold=threshold,
            trace_dir=trace,
        )
        result = run_task(cfg, on_step=lambda line: console.print(line, markup=False))
        if not json_:
            out.print(_table(result))
            if scene in (1, 2) or episodes is None:
                out.print(PAPER_ONLINE)
        console.print(f"trace: {result.trace}")
        if report is not None:
            path = add_to_report(report, result, scene)
            console.print(f"report: {path}")
        if json_:
            if compare:
                print_json(
                    {
                        "compare": [r.to_json(result.trace) for r in result.reports],
                        "trace": result.trace,
                    }
                )
            else:
                print_json(result.reports[0].to_json(result.trace))
        if result.error:
            console.print(
                f"[bold red]error:[/] {escape(result.error)}; the world was made safe, "
                f"trace saved to {escape(result.trace)}"
            )
            raise typer.Exit(130 if result.interrupted else 1)
