"""``avg train-audio``: train the sound classifier (paper's Bi-GRU or our best recipe)."""

from __future__ import annotations

from typing import Annotated

import typer

from avgcli.cli.common import (
    DatasetOpt,
    DeviceOpt,
    JsonOpt,
    ResumeOpt,
    SeedOpt,
    cpu_settings,
    handle_errors,
    is_main_rank,
    note,
    print_json,
    progress_bar,
)


def command(
    dataset: DatasetOpt,
    recipe: Annotated[
        str,
        typer.Option(
            "--recipe",
            help="paper (the paper's method), best (ours: a log-mel CNN), best-bands (best "
            "keeping where in frequency; run-task/eval-offline use it with --model) or "
            "best-gru (our earlier Bi-GRU recipe).",
        ),
    ] = "best",
    epochs: Annotated[
        int | None, typer.Option("--epochs", help="Maximum epochs (default: the recipe's).")
    ] = None,
    device: DeviceOpt = "cpu",
    seed: SeedOpt = None,
    folds: Annotated[
        int | None, typer.Option("--folds", help="K-fold cross-validation grouped by take.")
    ] = None,
    window: Annotated[
        float | None,
        typer.Option("--window", help="Cut recordings into windows of this many seconds."),
    ] = None,
    resume: ResumeOpt = False,
    out: Annotated[
        str | None,
        typer.Option("--out", help="Model folder name under models/ (default audio-RECIPE-SEED)."),
    ] = None,
    members: Annotated[
        int | None,
        typer.Option("--members", help="Ensemble size (default: the recipe's; best uses 3)."),
    ] = None,
    hold_out: Annotated[
        str | None,
        typer.Option(
            "--hold-out",
            help="Train without this contents (to measure how often its bottles are called "
            "unknown: eval-offline --audio-only --hold-out NAME). The model is not made active.",
        ),
    ] = None,
    unknown_rate: Annotated[
        float,
        typer.Option(
            "--unknown-rate",
            help="The unknown-sound threshold calls this share of known validation bottles "
            "unknown.",
        ),
    ] = 0.05,
    init_from: Annotated[
        str | None,
        typer.Option(
            "--init-from",
            help="Start from this trained audio model (its recipe, features and weights) and "
            "learn the contents the data set added since (record --new-object); docs/lab.md.",
        ),
    ] = None,
    json_: JsonOpt = False,
) -> None:
    """Train on tables/audio.parquet; writes models/audio-RECIPE-SEED and makes it active.

    Runs unchanged under torchrun (DDP: gloo on CPU, nccl on CUDA).
    """
    with handle_errors():
        cpu_settings()
        from avgcli.pipeline.train_audio import TrainAudioConfig, run_train_audio

        cfg = TrainAudioConfig(
            dataset=dataset,
            recipe=recipe,
            epochs=epochs,
            device=device,
            seed=seed,
            folds=folds,
            window=window,
            resume=resume,
            out=out,
            members=members,
            hold_out=hold_out,
            unknown_rate=unknown_rate,
            init_from=init_from,
        )
        main = is_main_rank()
        with progress_bar("train-audio", enabled=main and not json_) as update:
            result = run_train_audio(cfg, progress=update)
        if not main:
            return
        if json_:
            print_json(result)
        else:
            from avgcli.stats import fmt

            cv = (
                f", cross-validated {fmt(result['cv_accuracy'], result.get('cv_accuracy_ci'))}"
                if "cv_accuracy" in result
                else ""
            )
            val = fmt(result["val_accuracy"], result.get("val_accuracy_ci"))
            note(
                f"val accuracy {val} (the best epoch's; 95 % CI over the bottles){cv} in "
                f"{result['train_seconds']:.1f} s -> {result['model_dir']}"
            )
