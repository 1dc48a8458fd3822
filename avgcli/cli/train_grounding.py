"""``avg train-grounding``: train the visual-language grounding network."""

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
    epochs: Annotated[
        int | None,
        typer.Option(
            "--epochs", help="Epochs (default 6, 6-10 min on one thread of a 2-core CPU)."
        ),
    ] = None,
    width: Annotated[
        float | None, typer.Option("--width", help="Darknet width multiplier (default 1/8).")
    ] = None,
    full: Annotated[
        bool, typer.Option("--full", help="Full Darknet-53 (width 1, blocks 1-2-8-8-4).")
    ] = False,
    photometric: Annotated[
        bool,
        typer.Option(
            "--photometric/--no-photometric",
            help="Redraw light, colour, blur, noise and a few erased patches of every training "
            "image at each step (avgcli/grounding/augment.py).",
        ),
    ] = True,
    coarse_epochs: Annotated[
        int | None,
        typer.Option(
            "--coarse-epochs",
            help="The first N epochs see the pictures scaled down to --coarse-size pixels "
            "(multi-scale training: cheaper steps; the later epochs run at the full size). "
            "Default: the first half of the epochs (3 of 6); 0: every epoch at the full size.",
        ),
    ] = None,
    coarse_size: Annotated[
        int | None,
        typer.Option(
            "--coarse-size",
            help="Side of the coarse epochs' pictures, pixels, a multiple of 32 (default: three "
            "quarters of the pictures' side, rounded down to a multiple of 32: 192 for 256).",
        ),
    ] = None,
    device: DeviceOpt = "cpu",
    seed: SeedOpt = None,
    resume: ResumeOpt = False,
    out: Annotated[
        str | None, typer.Option("--out", help="Model folder name under models/.")
    ] = None,
    min_val_tra: Annotated[
        float | None,
        typer.Option(
            "--min-val-tra",
            help="Validation TRA a run must reach to be made active (default 0.85 for the "
            "default schedule on >= 500 training scenes, else none).",
        ),
    ] = None,
    retries: Annotated[
        int, typer.Option("--retries", help="Tries with another seed after a run under it.")
    ] = 1,
    init_from: Annotated[
        str | None,
        typer.Option(
            "--init-from",
            help="Fine-tune: start from this trained grounding model (a folder, e.g. the "
            "simulator's, or a model of this data set) with the few-example schedule "
            "(docs/annotate.md); new words of the data set get new embeddings.",
        ),
    ] = None,
    freeze: Annotated[
        str | None,
        typer.Option(
            "--freeze",
            help="With --init-from: none (default) or backbone (its weights stay as they start).",
        ),
    ] = None,
    json_: JsonOpt = False,
) -> None:
    """Train on tables/scenes + instructions; writes models/grounding-... and makes it active.

    The selection's thresholds are then set on the validation split. A run whose validation
    TRA stays under --min-val-tra (a collapsed run) is kept but not made active and trained
    again with another seed (--retries); if none reaches it, exit code 4.
    Runs unchanged under torchrun (DDP: gloo on CPU, nccl on CUDA; no retries there): the
    processes split each step's images, so `torchrun --nproc-per-node 2 -m avgcli
    train-grounding` runs the same schedule on two cores in less time.
    """
    with handle_errors():
        cpu_settings()
        from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

        cfg = TrainGroundingConfig(
            dataset=dataset,
            epochs=epochs,
            width=width,
            full=full,
            photometric=photometric,
            coarse_epochs=coarse_epochs,
            coarse_size=coarse_size,
            device=device,
            seed=seed,
            resume=resume,
            out=out,
            min_val_tra=min_val_tra,
            retries=retries,
            init_from=init_from,
            freeze=freeze,
        )
        main = is_main_rank()
        with progress_bar("train-grounding", enabled=main and not json_) as update:
            result = run_train_grounding(cfg, progress=update, note=note)
        if not main:
            return
        if json_:
            print_json(result)
        else:
            from avgcli.stats import fmt

            note(
                f"val TRA {fmt(result['val_tra'], result.get('val_tra_ci'))} "
                f"in {result['train_seconds']:.1f} s "
                f"-> {result['model_dir']}"
            )
