"""A run-task as a Rerun recording, built from its trace lines (see :mod:`avgcli.task.trace`).

:class:`RunRecorder` is a :class:`avgcli.task.trace.TraceObserver`: live, the trace hands it
each line with the arrays the line stores in files; :func:`avgcli.view.trace_to_rrd.convert`
reads a saved trace folder and feeds it the same lines and arrays, so a run recorded without
Rerun gives the same recording. Entity paths and timelines: :mod:`avgcli.view.paths`.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from avgcli.view import draw
from avgcli.view import paths as P
from avgcli.view.takes import log_motion

GREY, GREEN, BLUE, YELLOW, RED = (
    (170, 170, 170),
    (40, 220, 40),
    (40, 120, 255),
    (255, 210, 0),
    (255, 60, 60),
)
_BIG = {"parsed", "candidates", "destination", "detections", "posteriors", "beliefs", "gains",
        "summary", "t", "episode", "step"}  # fmt: skip


def run_blueprint(rr: Any) -> Any:
    """The layout: camera and depth | waveform, spectrogram, posterior | beliefs, text."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin=P.RGB, name="camera, boxes, attention"),
                rrb.Spatial2DView(origin=P.DEPTH, name="depth"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin=P.WAVEFORM, name="clip waveform"),
                rrb.Spatial2DView(origin=P.SPECTROGRAM, name="log-mel spectrogram"),
                rrb.BarChartView(origin=P.POSTERIOR, name="posterior over contents"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin=P.LISTEN, name="belief and EIG"),
                rrb.TextDocumentView(origin=P.INSTRUCTION, name="instruction"),
                rrb.TextDocumentView(origin=P.DECISION, name="decision"),
                rrb.TextLogView(origin=P.EVENTS, name="steps"),
            ),
            column_shares=[1.0, 1.0, 1.2],
        ),
        rrb.TimePanel(timeline=P.STEP, state="collapsed"),
        collapse_panels=True,
    )


class RunRecorder:
    """Logs trace lines to a Rerun recording stream ``rec`` (see the module docstring)."""

    def __init__(self, rec: Any, rr: Any) -> None:
        self.rec, self.rr = rec, rr
        self.n = 0  # the `step` timeline: index of the line in the run
        self.contents: list[str] | None = None
        self._cands: list[dict[str, Any]] = []
        self._dest: dict[str, Any] | None = None
        self._clip_steps: list[int] = []
        self._size: tuple[int, int] | None = None  # (W, H) of the last capture
        self._target: int | None = None  # index of the referred contents in the posteriors

    # -- entry point ------------------------------------------------------------------------
    def on_step(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        kind = str(line.get("step"))
        self._time(line, self.n)
        handler = getattr(self, f"_on_{kind}", None)
        if handler is not None:
            handler(line, data)
        self._event(kind, line)
        self.n += 1

    # -- helpers ----------------------------------------------------------------------------
    def _time(self, line: dict[str, Any], step: int) -> None:
        self.rec.set_time(P.STEP, sequence=step)
        self.rec.set_time(P.EPISODE, sequence=int(line.get("episode") or 0))
        if line.get("t") is not None:
            self.rec.set_time(P.WALL_TIME, timestamp=float(line["t"]))

    def _log(self, path: str, value: Any, static: bool = False) -> None:
        self.rec.log(path, value, static=static)

    def _event(self, kind: str, line: dict[str, Any]) -> None:
        rest = {k: v for k, v in line.items() if k not in _BIG and v is not None}
        text = f"{kind}: " + ", ".join(f"{k}={_short(v)}" for k, v in rest.items())
        level = "ERROR" if kind in ("error", "view_error") or kind.endswith("_failed") else "INFO"
        self._log(P.EVENTS, self.rr.TextLog(text.rstrip(": ,"), level=level))

    def _boxes(
        self, path: str, objs: list[dict[str, Any]], colour: Any, labels: list[str],
        show: bool = True,
    ) -> None:  # fmt: skip
        if not objs:
            self._log(path, self.rr.Clear(recursive=False))
            return
        self._log(
            path,
            self.rr.Boxes2D(
                array=np.array([o["box"] for o in objs], np.float32),
                array_format=self.rr.Box2DFormat.XYXY,
                colors=[colour] * len(objs),
                labels=labels,
                show_labels=show,
            ),
        )

    def _attention(self, obj: dict[str, Any] | None) -> None:
        att = None if obj is None else obj.get("attention")
        if att is None or self._size is None:
            self._log(P.ATTENTION, self.rr.Clear(recursive=False))
            return
        rgba = draw.attention_overlay(np.asarray(att, np.float32), self._size)
        self._log(P.ATTENTION, self.rr.Image(rgba, draw_order=5.0))

    def _label(self, i: int) -> str:
        return self.contents[i] if self.contents and i < len(self.contents) else str(i)

    # -- one handler per step kind ------------------------------------------------------------
    def _on_start(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        self.contents = line.get("contents")
        meta = {k: v for k, v in line.items() if k not in ("t", "episode", "step")}
        doc = "```json\n" + json.dumps(meta, indent=2, default=str) + "\n```"
        self._log(P.RUN, self.rr.TextDocument(doc, media_type="text/markdown"), static=True)

    def _on_episode(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        for root in (P.CAMERA, P.AUDIO, P.LISTEN, P.DECISION):
            self._log(root, self.rr.Clear(recursive=True))
        self._cands, self._dest, self._clip_steps, self._target = [], None, [], None
        md = (
            f"**{line.get('text', '')}**\n\npolicy: `{line.get('policy')}`, "
            f"scene type {line.get('scene_type')}, episode {line.get('episode')}"
        )
        self._log(P.INSTRUCTION, self.rr.TextDocument(md, media_type="text/markdown"))

    def _on_capture(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        rgb, depth = data.get("rgb"), data.get("depth")
        if rgb is not None:
            self._size = (int(rgb.shape[1]), int(rgb.shape[0]))
            self._log(P.RGB, self.rr.Image(rgb))
        if depth is not None:
            self._log(P.DEPTH, self.rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))

    def _on_ground(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        parsed = line.get("parsed")
        content = parsed.get("content") if isinstance(parsed, dict) else None
        self._target = (
            self.contents.index(content) if self.contents and content in self.contents else None
        )
        dets = line.get("detections") or []
        self._boxes(
            P.DETECTIONS,
            dets,
            GREY,
            [f"{d['cls']} {d['score']:.2f} (t {d['target']:.2f}, d {d['destination']:.2f})"
             for d in dets],
            show=False,  # on hover: the candidates' labels stay readable
        )  # fmt: skip
        self._cands = line.get("candidates") or []
        self._boxes(
            P.CANDIDATES,
            self._cands,
            GREEN,
            [f"#{k} {c['score']:.2f}" for k, c in enumerate(self._cands)],
        )
        self._dest = line.get("destination")
        dest = [self._dest] if self._dest else []
        self._boxes(P.DESTINATION, dest, BLUE, [f"bowl {d['score']:.2f}" for d in dest])
        self._attention(self._cands[0] if self._cands else self._dest)

    def _on_pick(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        i = int(line.get("candidate", 0))
        c = self._cands[i] if i < len(self._cands) else None
        self._clip_steps = []
        if c is not None:
            self._boxes(P.TARGET, [c], YELLOW, [f"picking #{i} ({c['score']:.2f})"])
            self._attention(c)
        self._log(P.PLACE, self.rr.Clear(recursive=False))

    def _on_perform(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        self._clip_steps.append(self.n)
        samples, sr = data.get("samples"), data.get("sample_rate")
        if samples is None or not sr:
            return
        pk = draw.peak(samples)
        label = f"{line.get('action')} ({len(samples) / sr:.2f} s, peak {pk:.3f})"
        strip = draw.waveform_strip(samples, int(sr), scale=pk or None)
        self._log(P.WAVEFORM, self.rr.LineStrips2D([strip], labels=[label], colors=[GREEN]))
        self._log(P.SPECTROGRAM, self.rr.Image(draw.spectrogram_image(samples, int(sr))))
        log_motion(self.rec, self.rr, data.get("meta") or {}, P.WAVEFORM_WRIST, P.WAVEFORM_MOTION)

    def _on_classify(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        posts = line.get("posteriors") or []
        beliefs = line.get("beliefs") or []
        gains = line.get("gains") or []
        for k, step in enumerate(self._clip_steps):
            self._time(line, step)  # after clip k, on the clip's step
            if k < len(posts):
                p = np.asarray(posts[k], np.float64)
                self._log(P.POSTERIOR, self.rr.BarChart(p))
                for j, v in enumerate(p):
                    part = self.rr.escape_entity_path_part(self._label(j))
                    self._log(f"{P.POSTERIOR_BY}/{part}", self.rr.Scalars(float(v)))
            if k < len(gains):
                for action, g in gains[k].items():
                    part = self.rr.escape_entity_path_part(str(action))
                    self._log(f"{P.EIG}/{part}", self.rr.Scalars(float(g)))
        target = self._target
        if target is not None:
            for k, step in enumerate(self._clip_steps[: len(beliefs)]):
                self._time(line, step)
                self._log(P.P_TARGET, self.rr.Scalars(float(beliefs[k][target])))
        self._time(line, self.n)
        verdict = {True: "holds the target", False: "does not hold the target", None: "?"}
        md = (
            f"bottle #{line.get('candidate')}: heard **{line.get('decided')}** → "
            f"{verdict[line.get('is_target')]}\n\nactions: {', '.join(line.get('actions') or [])}"
        )
        if line.get("p_target") is not None:
            md += f"\n\nP(target) {line.get('prior_target', 0) or 0:.3f} → {line['p_target']:.3f}"
        self._log(P.DECISION, self.rr.TextDocument(md, media_type="text/markdown"))
        self._clip_steps = []

    def _on_place(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        px = line.get("pixel")
        if px is not None:
            self._log(
                P.PLACE, self.rr.Points2D([px], colors=[BLUE], radii=[4.0], labels=["placed"])
            )
        if self._dest:
            self._attention(self._dest)
        self._log(P.TARGET, self.rr.Clear(recursive=False))

    def _on_put_back(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        self._log(P.TARGET, self.rr.Clear(recursive=False))

    def _on_answer(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        md = f"answer: **{'yes' if line.get('answer') else 'no'}**"
        self._log(P.DECISION, self.rr.TextDocument(md, media_type="text/markdown"))

    def _on_result(self, line: dict[str, Any], data: dict[str, Any]) -> None:
        s = line.get("success")
        if s is not None:
            self._log(P.SUCCESS, self.rr.Scalars(1.0 if s else 0.0))


def _short(v: Any) -> str:
    s = json.dumps(v, default=str) if not isinstance(v, str) else v
    return s if len(s) <= 80 else s[:77] + "..."
