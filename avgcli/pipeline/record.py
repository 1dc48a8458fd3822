"""``avg record``: record audio takes or scene snapshots from a driver into a data set.

Where each item lives and how its sidecar is written is :mod:`avgcli.manifest.files`.
A take or scene is finished when its sidecar exists (written last, atomically). Re-running
skips finished items; Ctrl-C keeps every finished item, removes the partial one, and leaves
a valid manifest that indexes exactly what is on disk. A full disk does the same and raises
:class:`DiskFullError` saying how many of the planned items are saved and that re-running
resumes (even when the manifest itself could not be saved: re-running re-indexes the disk).
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avgcli.drivers.base import ActionSpec, Driver
from avgcli.drivers.registry import driver_for
from avgcli.errors import DiskFullError, UsageError, unknown
from avgcli.fsio import remove_stale_temps
from avgcli.manifest.files import (
    AUDIO_DIR,
    SCENE_DIR,
    audio_paths,
    reindex,
    scene_paths,
    scene_split_indices,
    write_scene,
    write_take,
)
from avgcli.manifest.io import Dataset, check_writable
from avgcli.manifest.schema import SPLITS, Manifest, SplitName
from avgcli.seeding import stable_seed
from avgcli.task.episode import make_safe

#: A temp file untouched this long is a leftover of a killed writer (one take or scene is
#: written in milliseconds); younger ones may belong to another record running beside.
STALE_TEMP_S = 120.0
SAVE_EVERY_S = 5.0

Progress = Callable[[int, int, str], None]


@dataclass
class RecordConfig:
    """What to record. ``None`` means "take it from the manifest"."""

    dataset: Path = Path("datasets/paper")
    objects: list[str] = field(default_factory=list)
    actions: list[str] = field(default_factory=list)
    all: bool = False
    takes: int | None = None
    fill: tuple[float, float] | None = None
    scene: int | None = None
    count: int | None = None
    splits: list[str] = field(default_factory=list)  # with scene: only these splits ([] = all)
    driver: str | None = None
    driver_options: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    overwrite: bool = False
    new_object: bool = False  # add an --object the manifest does not list (pipeline/enrol.py)
    observer: Any = None  # has on_take(sidecar, samples) (e.g. avgcli.view.takes.TakeRecorder)


@dataclass
class RecordResult:
    dataset: str
    written: list[str] = field(default_factory=list)
    skipped: int = 0
    interrupted: bool = False
    failed: str | None = None
    seconds: float = 0.0
    audio_seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"dataset": self.dataset, "written": self.written, "skipped": self.skipped}


@dataclass(frozen=True)
class _Job:
    """One item to record: an audio take (all its actions) or one scene."""

    kind: str
    key: str  # object name or scene type
    index: int  # take or scene index
    actions: tuple[str, ...] = ()
    split: SplitName | None = None


# -- planning ------------------------------------------------------------------------------
def _check_fill(fill: tuple[float, float]) -> None:
    lo, hi = fill
    if not (0.0 <= lo <= 1.0 and 0.0 <= hi <= 1.0):
        raise UsageError(f"--fill {lo}:{hi} must lie within 0:1 (fractions of the bottle)")
    if hi < lo:
        raise UsageError(f"--fill {lo}:{hi} is reversed; write it low:high, e.g. --fill 0.2:0.8")
    if hi == lo:
        raise UsageError(f"--fill {lo}:{hi} is empty; give a range such as --fill 0.2:0.8")


def plan_audio(cfg: RecordConfig, m: Manifest, adding: list[str] | None = None) -> list[_Job]:
    """The audio takes to record; ``adding``: contents about to be added (not refused)."""
    if cfg.splits:
        raise UsageError("--split picks scene splits; add --scene N or drop --split")
    if cfg.all and cfg.objects:
        raise UsageError("--all records every content; drop --object or drop --all")
    objects = m.content_names if cfg.all or not cfg.objects else cfg.objects
    actions = m.action_names if cfg.all or not cfg.actions else cfg.actions
    if not cfg.all and not cfg.objects:
        raise UsageError("say what to record: --object NAME (and --action), --all, or --scene N")
    for o in objects:
        if o not in m.content_names and o not in (adding or []):
            err = unknown("content", o, m.content_names, "--object")
            raise UsageError(f"{err}; or add it as a new contents with --new-object")
    for a in actions:
        if a not in m.action_names:
            raise unknown("action", a, m.action_names, "--action")
    takes = cfg.takes if cfg.takes is not None else m.protocol.takes
    if takes < 1:
        raise UsageError(f"--takes {takes} must be at least 1")
    return [_Job("audio", o, t, tuple(actions)) for o in objects for t in range(takes)]


def plan_scenes(cfg: RecordConfig, m: Manifest) -> list[_Job]:
    assert cfg.scene is not None
    ids = [s.id for s in m.scene_types]
    try:
        st = m.scene_type(cfg.scene)
    except KeyError:
        raise UsageError(
            f"--scene {cfg.scene}: no such scene type; the manifest has {ids or 'none'}"
        ) from None
    if cfg.count is not None and cfg.count < 1:
        raise UsageError(f"--count {cfg.count} must be at least 1")
    for name in cfg.splits:
        if name not in SPLITS:
            raise unknown("split", name, list(SPLITS), "--split")
    if m.camera is None:
        raise UsageError("the data set has no camera settings; add `camera` to its manifest")
    counts: dict[SplitName, int] = {
        "train": st.scenes.train,
        "val": st.scenes.val,
        "test": st.scenes.test,
    }
    wanted = set(cfg.splits or SPLITS)
    return [
        _Job("scene", str(st.id), i, split=split)
        for i, split in scene_split_indices(counts, cfg.count)
        if split in wanted
    ]


def _action_spec(m: Manifest, name: str) -> ActionSpec:
    a = m.action(name)
    return ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)


def _record_take(
    ds: Dataset,
    driver: Driver,
    job: _Job,
    seed: int,
    fill_range: tuple[float, float],
    overwrite: bool,
    result: RecordResult,
    partial: list[Path],
    observer: Any = None,
) -> None:
    m = ds.manifest
    fill_rng = np.random.default_rng(stable_seed(seed, "fill", job.key, job.index))
    fill = float(fill_rng.uniform(*fill_range))
    todo = []
    for action in job.actions:
        flac, sidecar = audio_paths(ds.root, job.key, action, job.index)
        if sidecar.is_file() and flac.is_file() and not overwrite:
            result.skipped += 1
        else:
            todo.append((action, flac, sidecar))
    if not todo:
        return
    driver.hand_over(job.key, fill, job.index, seed)
    for action, flac, sidecar in todo:
        clip = driver.perform(_action_spec(m, action))
        samples = np.asarray(clip.samples, dtype=np.float32)
        if samples.ndim == 2:
            samples = samples.mean(axis=1)
        if clip.sample_rate != m.audio.sample_rate:
            import librosa

            samples = librosa.resample(
                samples, orig_sr=clip.sample_rate, target_sr=m.audio.sample_rate
            ).astype(np.float32)
        partial[:] = [flac, sidecar]
        if overwrite:
            sidecar.unlink(missing_ok=True)
        a = m.action(action)
        rec_id = write_take(
            ds,
            job.key,
            action,
            job.index,
            samples,
            m.audio.sample_rate,
            {
                "fill": round(fill, 4),
                "seed": seed,
                "driver": driver.name,
                "driver_options": {k: str(v) for k, v in driver.options.items()},
                "angular_velocity": a.angular_velocity,
                "angular_acceleration": a.angular_acceleration,
                "started": clip.started,
                "meta": clip.meta,
            },
        )
        partial.clear()
        result.written.append(rec_id)
        if observer is not None:  # e.g. the Rerun recorder of `record --rrd`
            observer.on_take(json.loads(sidecar.read_text()), samples)
        result.audio_seconds += len(samples) / m.audio.sample_rate


def _record_scene(
    ds: Dataset,
    driver: Driver,
    job: _Job,
    seed: int,
    overwrite: bool,
    result: RecordResult,
    partial: list[Path],
) -> None:
    m = ds.manifest
    assert m.camera is not None
    st = m.scene_type(int(job.key))
    rgb_path, depth_path, sidecar = scene_paths(ds.root, st.id, job.index)
    if sidecar.is_file() and rgb_path.is_file() and depth_path.is_file() and not overwrite:
        result.skipped += 1
        return
    scene_seed = stable_seed(seed, "scene", st.id, job.index)
    driver.new_scene(st, scene_seed)
    frame = driver.capture()
    if frame.rgb.shape != (m.camera.height, m.camera.width, 3) or frame.rgb.dtype != np.uint8:
        raise UsageError(
            f"driver {driver.name!r} returned an image of shape {frame.rgb.shape} "
            f"{frame.rgb.dtype}; the manifest's camera expects "
            f"({m.camera.height}, {m.camera.width}, 3) uint8"
        )
    partial[:] = [rgb_path, depth_path, sidecar]
    if overwrite:
        sidecar.unlink(missing_ok=True)
    rec_id = write_scene(
        ds,
        st.id,
        job.index,
        frame.rgb,
        frame.depth,
        m.camera.depth_scale,
        {
            "split": job.split,
            "seed": scene_seed,
            "driver": driver.name,
            "driver_options": {k: str(v) for k, v in driver.options.items()},
            "timestamp": frame.timestamp,
            "layout": frame.layout.to_json() if frame.layout is not None else None,
        },
    )
    partial.clear()
    result.written.append(rec_id)


def run_record(cfg: RecordConfig, progress: Progress | None = None) -> RecordResult:
    """Record what ``cfg`` asks for into ``cfg.dataset``. See the module docstring.

    Raises:
        UsageError: bad input (unknown content or action, bad fill range, missing manifest).

    Ctrl-C and driver faults do not raise: the finished work is saved and the result says
    ``interrupted`` or ``failed``, so that the caller can print a summary and exit non-zero.
    """
    ds = Dataset.open(cfg.dataset)
    check_writable(ds.root)  # before any work: the tracked protocol stays as checked out
    m = ds.manifest
    fill = cfg.fill or (m.protocol.fill.low, m.protocol.fill.high)
    _check_fill(fill)
    added: list[str] = []  # contents this run put into the manifest (--new-object)
    if cfg.new_object and cfg.objects and cfg.scene is None:
        from avgcli.pipeline.enrol import add_contents, check_new, normalise

        new = check_new(m, cfg.objects)
        cfg.objects = [normalise(o) for o in cfg.objects]
        if new:
            plan_audio(cfg, m, new)  # bad actions or takes are refused before the manifest changes
            with ds.transaction() as mm:
                add_contents(mm, new)
            m = Dataset.open(cfg.dataset).manifest
            added = new
    elif cfg.new_object:
        raise UsageError("--new-object adds the contents of --object to the manifest; add --object")
    jobs = plan_scenes(cfg, m) if cfg.scene is not None else plan_audio(cfg, m)
    seed = cfg.seed if cfg.seed is not None else m.provenance.seed
    driver = driver_for(m.driver, cfg.driver, cfg.driver_options)
    result = RecordResult(dataset=str(ds.root))
    raw = ds.root / (SCENE_DIR if cfg.scene is not None else AUDIO_DIR)
    remove_stale_temps(raw, STALE_TEMP_S)
    partial: list[Path] = []
    disk_full: DiskFullError | None = None
    t0 = time.perf_counter()
    last_save = t0
    try:
        driver.connect()
        driver.check_actions([_action_spec(m, a) for a in (jobs[0].actions if jobs else ())])
        driver.configure(sample_rate=m.audio.sample_rate, camera=m.camera, contents=m.content_names)
        for i, job in enumerate(jobs):
            if progress is not None:
                progress(i, len(jobs), f"{job.key} #{job.index}")
            if job.kind == "audio":
                _record_take(
                    ds, driver, job, seed, fill, cfg.overwrite, result, partial, cfg.observer
                )
            else:
                _record_scene(ds, driver, job, seed, cfg.overwrite, result, partial)
            if time.perf_counter() - last_save > SAVE_EVERY_S:
                with ds.transaction():
                    reindex(ds)
                last_save = time.perf_counter()
        if progress is not None:
            progress(len(jobs), len(jobs), "done")
    except KeyboardInterrupt:
        result.interrupted = True
        make_safe(driver, None)
    except UsageError:
        raise
    except DiskFullError as e:  # the finished items stay; the partial one goes below
        disk_full = e
        make_safe(driver, None)
    except Exception as e:  # DriverError or a driver library's own (RuntimeError, OSError)
        result.failed = f"{type(e).__name__}: {e}"
        make_safe(driver, None)
    finally:
        # The order matters: drop the partial item, index and save what is finished, then
        # release the hardware. The CLI prints the summary.
        for p in partial:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        remove_stale_temps(raw, STALE_TEMP_S)
        try:
            with ds.transaction() as mt:  # under the lock: another record may be indexing too
                reindex(ds)
                if added:  # a new contents nothing could be recorded of is taken out again
                    _drop_unrecorded(mt, added)
        except DiskFullError as e:  # no room for the manifest: a re-run re-indexes the disk
            disk_full = disk_full or e
        finally:
            driver.disconnect()
        result.seconds = time.perf_counter() - t0
    if disk_full is not None:
        raise _disk_full(disk_full, raw, jobs, result)
    return result


def _drop_unrecorded(m: Manifest, added: list[str]) -> None:
    """Remove the contents of ``added`` that no recording holds (they are the last ids)."""
    held = {r.object for r in m.recordings if r.kind == "audio"}
    gone = [n for n in added if n not in held]
    if gone:
        m.contents = [c for c in m.contents if c.name not in gone]


def _disk_full(
    e: DiskFullError, raw: Path, jobs: list[_Job], result: RecordResult
) -> DiskFullError:
    """``e`` saying how many of the planned items are saved and that re-running resumes."""
    audio = any(j.kind == "audio" for j in jobs)
    total = sum(len(j.actions) for j in jobs) if audio else len(jobs)
    done = len(result.written) + result.skipped
    if e.folder is None or raw in e.folder.parents:
        e.folder = raw  # the data set's raw/audio or raw/scenes, not one take's folder
    e.saved = f"{done} of {total} {'takes' if audio else 'scenes'} are saved"
    e.rerun = "run the same command again: it resumes"
    return e
