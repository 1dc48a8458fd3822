"""``avg build-dataset --import-audio DIR --pattern P``: a lab's own recordings into a data set.

Reads WAV/FLAC/OGG files of any rate, channel count and sample format (16-bit, 24-bit PCM,
32-bit float, ...), mixes them to mono (mean of the channels), resamples them to the
manifest's rate (polyphase, ``scipy.signal.resample_poly``), labels them from the file name
with a pattern such as ``{object}_{take}.wav`` or ``{object}/{action}/{take}.flac`` and
stores them the way ``avg record`` does (``raw/audio/<object>/<action>/<take>.flac`` plus a
JSON sidecar), indexed in the manifest. When the data set folder has no manifest, one is
created with the labels as contents (and ``--action`` or the pattern's actions).

Every file is read and checked before anything is written: a corrupt or empty file, or a
pattern that matches nothing, stops the import with one line and writes nothing.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import soundfile as sf

from avgcli import __version__
from avgcli.errors import UsageError
from avgcli.manifest.files import reindex, write_take
from avgcli.manifest.io import MANIFEST_NAME, Dataset, save_manifest
from avgcli.manifest.schema import Action, Content, DriverSettings, Manifest, Provenance

AUDIO_SUFFIXES = {".wav", ".flac", ".ogg", ".aiff", ".aif"}
FIELDS = {"object": r"(?P<object>.+?)", "take": r"(?P<take>\d+)", "action": r"(?P<action>[^/]+?)"}
Progress = Callable[[int, int, str], None]


def compile_pattern(pattern: str) -> re.Pattern[str]:
    """``{object}_{take}.wav`` -> an anchored regex over the file's path below DIR.

    ``{object}`` is required; ``{take}`` (digits) and ``{action}`` are optional; ``*``
    matches anything within a folder name. Everything else is literal.
    """
    parts = re.split(r"(\{[a-z_]+\}|\*)", pattern)
    out = []
    seen: set[str] = set()
    for p in parts:
        if p == "*":
            out.append(r"[^/]*")
        elif p.startswith("{") and p.endswith("}"):
            name = p[1:-1]
            if name not in FIELDS:
                raise UsageError(
                    f"--pattern {pattern!r}: unknown field {p}; use {{object}}, {{take}}, "
                    "{action}"
                )
            if name in seen:
                raise UsageError(f"--pattern {pattern!r}: {p} appears twice")
            seen.add(name)
            out.append(FIELDS[name])
        else:
            out.append(re.escape(p))
    if "object" not in seen:
        raise UsageError(f"--pattern {pattern!r} has no {{object}}; e.g. '{{object}}_{{take}}.wav'")
    return re.compile("^" + "".join(out) + "$")


def canonical_name(label: str) -> str:
    """A content or action name the manifest accepts: ``steel_nut_M3`` -> ``steel_nut_m3``."""
    name = re.sub(r"[^a-z0-9]+", "_", label.strip().lower()).strip("_")
    if not name:
        raise UsageError(f"label {label!r} has no letters or digits")
    return name if name[0].isalpha() else f"c_{name}"


def resample(y: np.ndarray, orig_sr: int, target_sr: int) -> np.ndarray:
    """Polyphase resampling ``(n,) -> (n * target / orig,)`` float32."""
    if orig_sr == target_sr:
        return y.astype(np.float32)
    from scipy.signal import resample_poly

    frac = Fraction(target_sr, orig_sr).limit_denominator(1000)
    return resample_poly(y, frac.numerator, frac.denominator).astype(np.float32)


def read_any(path: Path, target_sr: int) -> tuple[np.ndarray, dict]:
    """Read one audio file as mono float32 at ``target_sr``; info about the source.

    Raises:
        UsageError: unreadable, empty, or not finite.
    """
    try:
        info = sf.info(str(path))
        y, sr = sf.read(str(path), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, ValueError) as e:
        reason = str(e).split(">: ")[-1].split(f"{path}: ")[-1].removeprefix("Error : ")
        raise UsageError(f"{path} is not a readable audio file ({reason})") from None
    if y.shape[0] == 0:
        raise UsageError(f"{path} holds no samples (an empty audio file)")
    if not np.isfinite(y).all():
        raise UsageError(f"{path} holds NaN or infinite samples")
    mono = y.mean(axis=1)
    out = resample(mono, int(sr), target_sr)
    peak = float(np.abs(out).max())
    return out, {
        "source_rate": int(sr),
        "source_channels": int(y.shape[1]),
        "source_subtype": info.subtype,
        "source_peak": round(peak, 6),
    }


@dataclass
class _Item:
    src: Path
    rel: str
    object: str
    action: str
    take: int
    samples: np.ndarray
    info: dict


def _label_files(
    src: Path, pattern: str, action: str | None
) -> list[tuple[Path, str, str, str, str | None]]:
    regex = compile_pattern(pattern)
    files = sorted(p for p in src.rglob("*") if p.is_file() and p.suffix.lower() in AUDIO_SUFFIXES)
    if not files:
        raise UsageError(f"{src} holds no audio files (.wav, .flac, .ogg, .aiff)")
    out = []
    for p in files:
        rel = p.relative_to(src).as_posix()
        hit = regex.match(rel)
        if hit is None:
            continue
        g = hit.groupdict()
        act = g.get("action") or action or "shake"
        out.append((p, rel, g["object"], act, g.get("take")))
    if not out:
        raise UsageError(
            f"--pattern {pattern!r} matches none of the {len(files)} audio files in {src} "
            f"(e.g. {files[0].relative_to(src).as_posix()!r})"
        )
    return out


def _new_manifest(folder: Path, objects: list[str], actions: list[str], durations: list[float]):
    labels = sorted(set(objects))
    contents = [
        Content(id=i, name=name, display=name.replace("_", " "), plural=name.replace("_", " "))
        for i, name in enumerate(labels)
    ]
    duration = float(np.median(durations)) if durations else 2.0
    acts = [
        Action(name=a, angular_velocity=3.14, angular_acceleration=8.0, duration=round(duration, 3))
        for a in sorted(set(actions))
    ]
    return Manifest(
        name=folder.resolve().name,
        description=f"imported with avg build-dataset --import-audio ({len(objects)} files)",
        contents=contents,
        actions=acts,
        driver=DriverSettings(name="import"),
        provenance=Provenance(avg_version=__version__),
    )


def import_audio(
    folder: Path,
    src: Path,
    pattern: str,
    action: str | None = None,
    progress: Progress | None = None,
) -> tuple[Dataset, int, bool]:
    """Import ``src`` into the data set ``folder``. Returns (data set, files, created).

    The manifest is saved; the caller builds the table.
    """
    if not src.is_dir():
        raise UsageError(f"--import-audio {src}: no such folder")
    if action is not None:
        action = canonical_name(action)
    labelled = _label_files(src, pattern, action)
    created = not (folder / MANIFEST_NAME).is_file()
    target_sr = Dataset.open(folder).manifest.audio.sample_rate if not created else 16000
    items: list[_Item] = []
    auto_take: dict[tuple[str, str], int] = {}
    for i, (p, rel, obj, act, take) in enumerate(labelled):
        if progress is not None:
            progress(i, len(labelled), rel)
        o, a = canonical_name(obj), canonical_name(act)
        if take is None:
            t = auto_take.get((o, a), 0)
            auto_take[(o, a)] = t + 1
        else:
            t = int(take)
        y, info = read_any(p, target_sr)
        items.append(_Item(p, rel, o, a, t, y, info))
    keys = [(it.object, it.action, it.take) for it in items]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise UsageError(
            f"--pattern {pattern!r} gives two files the same label {dup} (object, action, take); "
            "add {take} or {action} to the pattern"
        )
    if created:
        m = _new_manifest(
            folder,
            [it.object for it in items],
            [it.action for it in items],
            [len(it.samples) / target_sr for it in items],
        )
        folder.mkdir(parents=True, exist_ok=True)
        save_manifest(folder, m)
    ds = Dataset.open(folder)
    m = ds.manifest
    for it in items:
        if it.object not in m.content_names:
            from avgcli.errors import unknown

            raise unknown("content", it.object, m.content_names, f"file {it.rel}")
        if it.action not in m.action_names:
            from avgcli.errors import unknown

            raise unknown("action", it.action, m.action_names, f"file {it.rel} (--action)")
    for it in items:
        peak = max(1.0, float(np.abs(it.samples).max()))  # FLAC is fixed point: no clipping
        write_take(
            ds,
            it.object,
            it.action,
            it.take,
            it.samples / peak,
            target_sr,
            {
                "fill": None,
                "seed": None,
                "driver": "import",
                "source": str(it.src.resolve()),
                **it.info,
            },
        )
    with ds.transaction():
        reindex(ds)
    return ds, len(items), created
