"""``avg build-dataset --import-audio DIR --pattern P``: a lab's own recordings into a data set.

Reads WAV/FLAC/OGG files of any rate, channel count and sample format (16-bit, 24-bit PCM,
32-bit float, ...), mixes them to mono (mean of the channels), resamples them to the
manifest's rate (polyphase, ``scipy.signal.resample_poly``), labels them from the file name
with a pattern such as ``{object}_{take}.wav`` or ``{object}/{action}/{take}.flac`` and
stores them the way ``avg record`` does (``raw/audio/<object>/<action>/<take>.flac`` plus a
JSON sidecar), indexed in the manifest. When the data set folder has no manifest, one is
created with the labels as contents (and ``--action`` or the pattern's actions).

Every file is read and checked before anything is written: a corrupt, empty or truncated
file (a WAV whose header promises more samples than it holds: a recorder that crashed, a copy
cut short), one shorter than the front end's analysis window (``audio.mfcc.window_s``), or a
pattern that matches nothing, stops the import with one line and writes nothing.
"""

from __future__ import annotations

import re
import struct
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
from avgcli.manifest.schema import (
    Action,
    Content,
    DriverSettings,
    Manifest,
    MfccSettings,
    Provenance,
)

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


def wav_data_sizes(path: Path) -> tuple[int, int] | None:
    """``(promised, present)`` bytes of a RIFF/WAVE file's ``data`` chunk, from its header
    and from the file's length; None for any other file or a header that promises nothing
    (0 or 0xFFFFFFFF: a streaming writer's placeholder). libsndfile silently reads a
    truncated WAV as whatever is left, so this is how a cut-short copy is found."""
    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] not in (b"RIFF", b"RIFX") or head[8:12] != b"WAVE":
            return None
        endian = "<" if head[:4] == b"RIFF" else ">"
        size = path.stat().st_size
        pos = 12
        while pos + 8 <= size:
            f.seek(pos)
            cid, n = struct.unpack(endian + "4sI", f.read(8))
            if cid == b"data":
                if n in (0, 0xFFFFFFFF):
                    return None
                return n, size - (pos + 8)
            pos += 8 + n + (n & 1)  # chunks are padded to an even length
    return None


def read_any(
    path: Path, target_sr: int, mfcc: MfccSettings | None = None
) -> tuple[np.ndarray, dict]:
    """Read one audio file as mono float32 at ``target_sr``; info about the source.

    ``mfcc``: the front end's settings; a recording shorter than one analysis window
    (``mfcc.window_s`` seconds) is refused (default: the manifest schema's defaults).

    Raises:
        UsageError: unreadable, empty, truncated, shorter than one analysis window, or not
            finite.
    """
    try:
        info = sf.info(str(path))
        y, sr = sf.read(str(path), dtype="float32", always_2d=True)
        sizes = wav_data_sizes(path)
    except (sf.LibsndfileError, RuntimeError, ValueError, OSError, struct.error) as e:
        reason = str(e).split(">: ")[-1].split(f"{path}: ")[-1].removeprefix("Error : ")
        raise UsageError(f"{path} is not a readable audio file ({reason})") from None
    if sizes is not None and sizes[0] > sizes[1]:
        frame_bytes = info.channels * _PCM_BYTES.get(info.subtype, 0)
        what = (
            f"{sizes[0] // frame_bytes / sr:.3f} s of samples but holds {y.shape[0] / sr:.3f} s"
            if frame_bytes
            else f"{sizes[0]} bytes of samples but holds {sizes[1]}"
        )
        raise UsageError(
            f"{path} is truncated: its header promises {what} (a recorder that stopped or a "
            "copy cut short); copy or export it again, or leave it out"
        )
    if y.shape[0] == 0:
        raise UsageError(f"{path} holds no samples (an empty audio file)")
    window_s = (mfcc or MfccSettings.model_validate({})).window_s
    if y.shape[0] < round(window_s * sr):
        raise UsageError(
            f"{path} is {1000 * y.shape[0] / sr:.1f} ms long, shorter than one analysis window "
            f"({1000 * window_s:.0f} ms, audio.mfcc.window_s): leave it out or record it again"
        )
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


#: Bytes per sample of the uncompressed WAV subtypes (for the samples a header promises).
_PCM_BYTES = {
    "PCM_U8": 1,
    "PCM_S8": 1,
    "PCM_16": 2,
    "PCM_24": 3,
    "PCM_32": 4,
    "FLOAT": 4,
    "DOUBLE": 8,
    "ULAW": 1,
    "ALAW": 1,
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
    audio = Dataset.open(folder).manifest.audio if not created else None
    target_sr = audio.sample_rate if audio is not None else 16000
    mfcc = audio.mfcc if audio is not None else None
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
        y, info = read_any(p, target_sr, mfcc)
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
