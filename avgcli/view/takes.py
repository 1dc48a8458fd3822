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
        wrist = meta.get("wrist_speed")
        if wrist:
            pairs = np.asarray(wrist, np.float64).reshape(-1, 2)
            peak = float(np.max(np.abs(pairs[:, 1]))) if len(pairs) else 0.0
            rec.log(P.TAKE_WRIST, rr.LineStrips2D([draw.series_strip(pairs, peak or None)],
                                                  labels=[f"wrist {peak:.2f} rad/s"],
                                                  colors=[WRIST]))  # fmt: skip
            rec.log(P.TAKE_PEAK, rr.Scalars(peak))
            info += f", peak wrist speed {peak:.2f} rad/s"
        else:
            rec.log(P.TAKE_WRIST, rr.Clear(recursive=False))
        marks = [(k, meta[k]) for k in ("motion_start", "motion_end") if _num(meta.get(k))]
        if marks:
            rec.log(P.TAKE_MOTION, rr.LineStrips2D([draw.marker(float(t)) for _, t in marks],
                                                   labels=[k for k, _ in marks],
                                                   colors=[MOTION] * len(marks)))  # fmt: skip
            info += ", motion " + " - ".join(f"{float(t):.2f} s" for _, t in marks)
        else:
            rec.log(P.TAKE_MOTION, rr.Clear(recursive=False))
        rec.log(P.TAKE_INFO, rr.TextLog(info))
        self.n += 1


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)
