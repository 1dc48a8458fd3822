"""``avg build-dataset``: turn a data set's recordings into its Parquet tables.

* the audio table (:mod:`avgcli.audio.table`) from the audio recordings, optionally after
  importing a lab's own recordings (:mod:`avgcli.audio.importer`);
* the scene and instruction tables from the scene recordings, through
  ``avgcli.grounding.tables.build_scene_tables`` (skipped with a note while that step is not
  built in this version);
* ``--import-annotations FILE``: first the layouts of a labelled COCO file
  (:mod:`avgcli.pipeline.import_annotations`), with a warning line when objects got their
  position from the table plane because their image had no depth.

The instruction table reports its rows and distinct ``(scene, sentence)`` pairs per split, and
the quotas that a split with few scenes cut (``avgcli.grounding.tables.generate_instructions``).

With no recordings at all the command stops with one line and writes nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgcli.audio.importer import import_audio
from avgcli.audio.table import build_audio_table
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset, check_writable

Progress = Callable[[int, int, str], None]


@dataclass
class BuildDatasetConfig:
    dataset: Path = Path("datasets/paper")
    import_audio: Path | None = None
    pattern: str | None = None
    action: str | None = None
    import_annotations: Path | None = None  # a labelled COCO file (docs/annotate.md)
    images: Path | None = None  # where its images are (default: the file's folder)
    only: str | None = None  # audio or scenes: build that table alone (the others stay)


def run_build_dataset(
    cfg: BuildDatasetConfig, progress: Progress | None = None, note: Callable[[str], None] = print
) -> dict[str, Any]:
    """Build every table the data set's recordings allow; returns the ``--json`` object."""
    if cfg.import_audio is not None:
        if not cfg.pattern:
            raise UsageError("--import-audio needs --pattern, e.g. --pattern '{object}_{take}.wav'")
        check_writable(cfg.dataset)
        _, n, created = import_audio(
            cfg.dataset, cfg.import_audio, cfg.pattern, cfg.action, progress
        )
        note(
            f"imported {n} recordings from {cfg.import_audio}"
            + (f"; created {cfg.dataset}/manifest.json" if created else "")
        )
    elif cfg.pattern or cfg.action:
        raise UsageError("--pattern and --action go with --import-audio DIR")
    annotations = None
    if cfg.import_annotations is not None:
        from avgcli.pipeline.import_annotations import import_annotations

        annotations = import_annotations(
            Dataset.open(cfg.dataset), cfg.import_annotations, cfg.images, progress
        )
        note(f"imported {annotations['scenes']} labelled scenes ({annotations['matched']} "
             f"recorded, {annotations['new']} new) from {cfg.import_annotations}")  # fmt: skip
        for u in annotations["unsupported"]:
            note(f"scene {u['scene_id']} cannot carry its {u['instruction_type']} instruction: "
                 f"{u['reason']}")  # fmt: skip
        if annotations["objects_without_depth"]:
            note(depth_warning(annotations))
    elif cfg.images is not None:
        raise UsageError("--images DIR goes with --import-annotations FILE")
    ds = Dataset.open(cfg.dataset)
    check_writable(ds.root)  # before any work: the tracked protocol stays as checked out
    recs = ds.manifest.recordings
    n_audio = sum(r.kind == "audio" for r in recs)
    n_scene = sum(r.kind == "scene" for r in recs)
    if not recs:
        raise UsageError(
            f"data set {ds.root} has no recordings; record some with "
            f"`avg record --dataset {ds.root} --all` or import them with --import-audio DIR"
        )
    if cfg.only not in (None, "audio", "scenes"):
        raise UsageError(f"--only {cfg.only!r}: use audio or scenes")
    if cfg.only is not None and not (n_audio if cfg.only == "audio" else n_scene):
        how = "--all" if cfg.only == "audio" else "--scene N"
        raise UsageError(
            f"--only {cfg.only}: data set {ds.root} has no {cfg.only.rstrip('s')} recordings; "
            f"record some with `avg record --dataset {ds.root} {how}`"
        )
    tables: dict[str, dict[str, Any]] = {}
    if n_audio and cfg.only in (None, "audio"):
        entry = build_audio_table(ds, progress)
        tables["audio"] = {"path": str(ds.root / entry.path), "rows": entry.rows}
    if n_scene and cfg.only in (None, "scenes"):
        from avgcli.grounding.tables import build_scene_tables

        for name, info in build_scene_tables(ds, progress).items():
            tables[name] = {"path": str(ds.root / info["path"]), "rows": info["rows"]}
            tables[name].update({k: info[k] for k in ("splits", "cut") if k in info})
    built = {name: ds.manifest.tables[name] for name in tables}
    with ds.transaction() as m:  # merge: models registered meanwhile stay
        m.tables.update(built)
    result: dict[str, Any] = {"dataset": str(ds.root), "tables": tables}
    if annotations is not None:
        result["annotations"] = annotations
    return result


def depth_warning(annotations: dict[str, Any]) -> str:
    """The one line saying how many imported objects got the table-plane guess, and the fix."""
    return (
        f"warning: {annotations['objects_without_depth']} objects of "
        f"{annotations['images_without_depth']} images got positions on the table plane "
        "(z = 0, 5-15 mm off) because no depth image was found; put 16-bit depth PNGs in "
        "millimetres under depth/ beside images/ (same file names) and import again"
    )


def instruction_lines(info: dict[str, Any]) -> list[str]:
    """The instruction table's rows per split, and one line when few scenes cut the quotas
    (``info``: the ``instructions`` entry of the ``--json`` object's ``tables``)."""
    parts = []
    for split, c in info.get("splits", {}).items():
        parts.append(f"{split} {c['rows']} rows ({c['distinct']} distinct)" if c["rows"]
                     else f"{split} 0")  # fmt: skip
    lines = ["instructions per split: " + ", ".join(parts)] if parts else []
    if info.get("cut"):
        cuts = ", ".join(
            f"{c['type']} {c['split']} {c['quota']} -> {c['rows']} ({c['scenes']} scene"
            + ("s)" if c["scenes"] != 1 else ")")
            for c in info["cut"]
        )
        lines.append(
            f"instructions: quotas cut for few scenes (each sentence of a scene once): {cuts}; "
            "record more scenes for the full quotas"
        )
    return lines
