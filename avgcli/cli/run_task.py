"""``avg run-task``: carry out an instruction in the closed loop on a driver, live."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from avgcli.cli.common import (
    CalibrateOpt,
    ConfidenceOpt,
    DatasetOpt,
    DeviceOpt,
    DriverOpt,
    DriverOptsOpt,
    JsonOpt,
    MaxActionsOpt,
    SeedOpt,
    UnknownOpt,
    add_row,
    console,
    cpu_settings,
    handle_errors,
    note,
    out,
    print_json,
)
from avgcli.cli.view import RrdOpt, ViewOpt, ViewWebOpt, recording
from avgcli.drivers.registry import parse_options
from avgcli.pipeline.run_task import PolicyReport, RunTaskConfig, RunTaskResult, run_task
from avgcli.pipeline.systems import ListenSettings
from avgcli.stats import fmt, fmt_points

PAPER_ONLINE = (
    "paper, online: audio-visual OTSR 45.4 % / 41.2 % (scenes 1 / 2), no-audio 24.7 % / 22.3 %"
)


#: The paper's online OTSR (Sec. VI-D) per scene type and policy.
PAPER_ONLINE_OTSR = {
    1: {"audio-visual": 0.454, "no-audio": 0.247},
    2: {"audio-visual": 0.412, "no-audio": 0.223},
}


def _label(r: PolicyReport) -> str:
    return r.policy if r.system is None else f"{r.system} ({r.policy}, {r.model or 'no model'})"


def _table(result: RunTaskResult) -> Table:
    table = Table(
        "policy" if result.reports[0].system is None else "system",
        "episodes",
        "OTSR [95 % CI]",
        "sound actions / task",
        "grounding misses",
        title="run-task",
    )
    for r in result.reports:
        add_row(
            table,
            _label(r),
            str(len(r.episodes)),
            fmt(r.otsr, r.otsr_ci),
            f"{r.actions_per_task:.2f}",
            _misses(r),
        )
    gain = result.ours_minus_paper()
    if gain is not None:
        add_row(
            table,
            "ours − paper (paired)",
            str(gain["episodes"]),
            fmt_points(gain["otsr"], gain["otsr_ci"]),
            f"{gain['actions_per_task']:+.2f}",
            "",
        )
    return table


def _misses(r: PolicyReport) -> str:
    """``"empty_grasp 2, not_a_bowl 1"`` (kinds with a count), or ``"0"``."""
    got = [f"{k} {n}" for k, n in r.misses.items() if n]
    return ", ".join(got) if got else "0"


def add_to_report(folder: Path, result: RunTaskResult, scene: int | None) -> Path:
    """Append the online comparison (OTSR, sound actions per task) to a report folder: the
    paper's published OTSR, then each run of this command (with ``--compare``: the paper's
    system on our simulator, no-audio, ours) on the same episodes."""
    from avgcli.report import Report, markdown_table

    rep = Report(folder)
    title = f"Online: scene {scene}" if scene is not None else "Online"
    rows: list[list[object]] = []
    published = PAPER_ONLINE_OTSR.get(scene or 0, {})
    for policy, x in published.items():
        actions = "0" if policy == "no-audio" else "4 per bottle"
        rows.append([f"paper, published ({policy})", "", fmt(x), actions, ""])
    rows += [
        [_label(r), len(r.episodes), fmt(r.otsr, r.otsr_ci), f"{r.actions_per_task:.2f}",
         _misses(r)]
        for r in result.reports
    ]
    gain = result.ours_minus_paper()
    if gain is not None:
        rows.append(
            [
                "**ours − paper (paired by episode)**",
                gain["episodes"],
                f"**{fmt_points(gain['otsr'], gain['otsr_ci'])}**",
                f"{gain['actions_per_task']:+.2f}",
                "",
            ]
        )
    md = markdown_table(
        ["system", "episodes", "OTSR [95 % CI]", "sound actions / task", "grounding misses"], rows
    )
    rep.add_section(
        title,
        md + f"\n\n{PAPER_ONLINE}. 95 % CI: Wilson (each episode a fresh scene). "
        f"Trace: `{result.trace}`.",
    )
    key = f"online.scene{scene}" if scene is not None else "online.any"
    rep.set(key, [r.to_json(result.trace) for r in result.reports])
    if gain is not None:
        rep.set(f"{key}_ours_minus_paper", gain)
    return rep.write()


def command(
    dataset: DatasetOpt,
    instruction: Annotated[str | None, typer.Argument(help="The instruction, in quotes.")] = None,
    scene: Annotated[
        int | None, typer.Option("--scene", help="Scene type for a fresh scene.")
    ] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", "-k", help="Draw K instructions on fresh scenes.")
    ] = None,
    system: Annotated[
        str | None,
        typer.Option(
            "--system",
            help="ours (default: best-recipe model, active listening), paper (paper-recipe "
            "model, all four actions, vote) or no-audio (the paper's baseline).",
        ),
    ] = None,
    policy: Annotated[
        str | None,
        typer.Option(
            "--policy",
            help="Instead of --system: listen with the active (or --audio-model) model by "
            "this policy: audio-visual (all four actions), active or no-audio.",
        ),
    ] = None,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare",
            help="Run the systems paper (paper-recipe model, all four actions, vote), no-audio "
            "and ours (best model, active listening) on the same episodes.",
        ),
    ] = False,
    audio_model: Annotated[
        Path | None,
        typer.Option(
            "--audio-model",
            help="Audio model key or folder (default: active; with --compare: ours, default "
            "the active best-recipe model, else the newest).",
        ),
    ] = None,
    paper_model: Annotated[
        Path | None,
        typer.Option(
            "--paper-model",
            help="--compare: the paper system's audio model (default: the newest paper-recipe "
            "model).",
        ),
    ] = None,
    grounding_model: Annotated[
        Path | None, typer.Option("--grounding-model", help="Grounding model folder.")
    ] = None,
    confidence: ConfidenceOpt = None,
    max_actions: MaxActionsOpt = None,
    calibrate: CalibrateOpt = None,
    unknown: UnknownOpt = None,
    report: Annotated[
        Path | None,
        typer.Option("--report", help="Add the results as a section of this report folder."),
    ] = None,
    trace: Annotated[
        Path | None, typer.Option("--trace", help="Trace folder (default: dataset/traces/...).")
    ] = None,
    phrasings: Annotated[
        Path | None,
        typer.Option(
            "--phrasings",
            help="With --episodes: word each drawn instruction with a phrasing from this file "
            "(TYPE<TAB>TEMPLATE a line; docs/grounding.md).",
        ),
    ] = None,
    driver: DriverOpt = None,
    driver_opt: DriverOptsOpt = None,
    seed: SeedOpt = None,
    rrd: RrdOpt = None,
    view: ViewOpt = False,
    view_web: ViewWebOpt = False,
    device: DeviceOpt = "cpu",
    json_: JsonOpt = False,
) -> None:
    """Capture, ground, then pick, listen (yaw, roll, pitch, shake), and place or put back.

    Every step is shown and saved as a trace (JSON lines + clips). A driver fault or Ctrl-C
    puts the bottle back, saves the trace and exits non-zero. --rrd FILE.rrd also records
    the run for the Rerun viewer as it happens (docs/view.md).
    """
    with handle_errors():
        cpu_settings()
        cfg = RunTaskConfig(
            instruction=instruction,
            dataset=dataset,
            scene=scene,
            episodes=episodes,
            policy=policy,
            system=system,
            compare=compare,
            seed=seed,
            driver=driver,
            driver_options=parse_options(list(driver_opt or [])),
            audio_model=audio_model,
            grounding_model=grounding_model,
            listen=ListenSettings(confidence, max_actions, calibrate, unknown=unknown),
            trace_dir=trace,
            paper_model=paper_model,
            phrasings=phrasings,
            device=device,
        )
        with recording("avg run-task", rrd, view, view_web, blueprint="run") as session:
            if session is not None:
                from avgcli.view.recorder import RunRecorder

                cfg.observer = RunRecorder(session.rec, session.rr)
            result = run_task(cfg, on_step=note)
        if result.phrasings is not None and not json_:
            p = result.phrasings
            acc = "-" if p["parse_accuracy"] is None else f"{p['parse_accuracy']:.1%}"
            note(f"phrasings {p['file']}: {p['n']} instructions, parse accuracy {acc}", stdout=True)
        if not json_:
            out.print(_table(result))
            if scene in (1, 2) or episodes is None:
                note(PAPER_ONLINE, stdout=True)
        note(f"trace: {result.trace}")
        if report is not None:
            path = add_to_report(report, result, scene)
            note(f"report: {path}")
        if json_:
            extra: dict[str, object] = {}
            if result.phrasings is not None:
                extra["phrasings"] = result.phrasings
            if result.notices:
                extra["notices"] = result.notices
            if compare:
                print_json(
                    {
                        "compare": [r.to_json(result.trace) for r in result.reports],
                        "ours_minus_paper": result.ours_minus_paper(),
                        "trace": result.trace,
                        **extra,
                    }
                )
            else:
                print_json({**result.reports[0].to_json(result.trace), **extra})
        if result.error:
            console.print(
                f"[bold red]error:[/] {escape(result.error)}; the world was made safe, "
                f"trace saved to {escape(result.trace)}"
            )
            raise typer.Exit(130 if result.interrupted else 1)
