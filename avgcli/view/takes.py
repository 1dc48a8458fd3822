"""``avg record --rrd``: each take's waveform and spectrogram, and, where the driver reports it
(the ``ur`` driver's clip meta ``wrist_speed``, ``motion_start``, ``motion_end``, seconds on the
clip's clock), the wrist joint speed during the motion on the same time axis as the sound, so
a lab sees at once when the microphone and the motion are out of step.

Timelines: ``take`` (one step per recorded clip) and ``wall_time`` (the clip's start).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from avgcli.view import draw
from avgcli.view import paths as P

SOUND, WRIST, MOTION = (40, 220, 40), (255, 140, 0), (120, 160, 255)


def take_blueprint(rr: Any) -> Any:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Spatial2DView(origin=P.TAKE_PLOT, name="sound (green) and wrist speed (orange)"),
            rrb.Horizontal(
                rrb.Spatial2DView(origin=P.TAKE_SPECTROGRAM, name="log-mel spectrogram"),
                rrb.TimeSeriesView(origin=P.TAKE_PEAK, name="peak wrist speed (rad/s)"),
                rrb.TextLogView(origin=P.TAKE_INFO, name="takes"),
            ),
        ),
        rrb.TimePanel(timeline=P.TAKE, state="collapsed"),
        collapse_panels=True,
    )


class TakeRecorder:
    """Logs recorded clips (``on_take``) to a Rerun recording stream ``rec``."""

    def __init__(self, rec: Any, rr: Any) -> None:
        self.rec, self.rr = rec, rr
        self.n = 0

    def on_take(self, sidecar: dict[str, Any], samples: np.ndarray) -> None:
        """One clip: ``sidecar`` as written next to the FLAC (``id``, ``sample_rate``,
        ``meta``, ...), ``samples`` (n,) float32 in [-1, 1]."""
        rr, rec = self.rr, self.rec
        sr = int(sidecar["sample_rate"])
        meta = sidecar.get("meta") or {}
        started = sidecar.get("started")
        rec.set_time(P.TAKE, sequence=self.n)
        rec.set_time(
            P.WALL_TIME,
            timestamp=float(started) if isinstance(started, int | float) else time.time(),
        )
        label = str(sidecar.get("id", self.n))
        pk = draw.peak(samples)
        strip = draw.waveform_strip(samples, sr, scale=pk or None)
        rec.log(P.TAKE_WAVEFORM, rr.LineStrips2D([strip], labels=[f"{label} (peak {pk:.3f})"],
                                                 colors=[SOUND]))  # fmt: skip
        rec.log(P.TAKE_SPECTROGRAM, rr.Image(draw.spectrogram_image(samples, sr)))
        info = f"{label}: {len(samples) / sr:.2f} s, fill {sidecar.get('fill')}"
        peak = log_motion(rec, rr, meta, P.TAKE_WRIST, P.TAKE_MOTION)
        if peak is not None:
            rec.log(P.TAKE_PEAK, rr.Scalars(peak))
            info += f", peak wrist speed {peak:.2f} rad/s"
        marks = [float(meta[k]) for k in ("motion_start", "motion_end") if _num(meta.get(k))]
        if marks:
            info += ", motion " + " - ".join(f"{t:.2f} s" for t in marks)
        rec.log(P.TAKE_INFO, rr.TextLog(info))
        self.n += 1


def log_motion(rec: Any, rr: Any, meta: dict[str, Any], wrist: str, motion: str) -> float | None:
    """The clip meta's wrist speed (``wrist_speed`` pairs) and motion window (``motion_start``,
    ``motion_end``) as lines on the waveform's time axis; returns the peak speed (rad/s), or
    None when the meta has no (readable) ``wrist_speed``."""
    pairs = _pairs(meta.get("wrist_speed"))
    peak = None
    if pairs is not None and len(pairs):
        peak = float(np.max(np.abs(pairs[:, 1])))
        strip = draw.series_strip(pairs, peak or None)
        label = f"wrist {peak:.2f} rad/s"
        rec.log(wrist, rr.LineStrips2D([strip], labels=[label], colors=[WRIST]))
    else:
        rec.log(wrist, rr.Clear(recursive=False))
    marks = [(k, float(meta[k])) for k in ("motion_start", "motion_end") if _num(meta.get(k))]
    if marks:
        rec.log(motion, rr.LineStrips2D([draw.marker(t) for _, t in marks],
                                        labels=[k for k, _ in marks],
                                        colors=[MOTION] * len(marks)))  # fmt: skip
    else:
        rec.log(motion, rr.Clear(recursive=False))
    return peak


def _pairs(v: Any) -> np.ndarray | None:
    """``[[t_s, rad_per_s], ...]`` as an (n, 2) array; None when absent or malformed."""
    if not v:
        return None
    try:
        a = np.asarray(v, np.float64)
    except (TypeError, ValueError):
        return None
    return a if a.ndim == 2 and a.shape[1] == 2 and np.isfinite(a).all() else None


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)
