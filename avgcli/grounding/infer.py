"""Grounding for the closed loop: image + depth + sentence -> candidate bottles and destination.

    g = Grounder.load(model_dir, manifest)
    out = g.ground(rgb (H, W, 3) uint8, depth (H, W) float32 metres, "Find the bottle ...")
    out.candidates[0].position   # robot frame, metres

Candidates are the detected bottles whose target score is above ``threshold`` (0.5), best
first (if none passes, the single best bottle; for a relational reference, which the lexical
parse recognises, only the best one); the destination is the detected bowl with the
highest destination score when the sentence names a bowl, else ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from avgcli import compute
from avgcli.errors import UsageError
from avgcli.grounding.absent import absent_message
from avgcli.grounding.model import GroundingConfig, GroundingNet
from avgcli.grounding.parse import ParsedInstruction, bowl_colours, parse_instruction
from avgcli.grounding.scores import SceneScores, score_scenes
from avgcli.grounding.vocab import Vocab
from avgcli.manifest.schema import Manifest

#: Detections scoring below this (objectness x class probability) take no part in the
#: selection (see :func:`select`).
MIN_DETECTION = 0.5

#: The relation check chooses among the bottles scoring at least this (or the model's own
#: ``min_detection`` where that is lower): a bottle on or behind a landmark is partly hidden
#: and scores lower, and the geometry, not the score, is what tells it from clutter there.
RELATION_FLOOR = 0.5


@dataclass
class GroundedObject:
    """One grounded object. ``box`` ``(x0, y0, x1, y1)`` and ``centre`` ``(u, v)`` in pixels,
    ``position`` robot-frame ``(x, y, z)`` metres (NaN without depth), ``score`` in [0, 1];
    ``attention`` the region attention beta over the stride-16 grid ``(H / 16, W / 16)``,
    averaged over the heads (sums to 1), or None."""

    cls: str
    box: tuple[float, float, float, float]
    centre: tuple[float, float]
    position: tuple[float, float, float]
    score: float
    attention: np.ndarray | None = None


@dataclass
class Grounding:
    """``detections``: every box of the candidate head that took part (detection score at
    least ``min_detection``), as ``{"cls", "box", "score", "target", "destination"}`` with
    the box in pixels and the scores in [0, 1]. ``absent``: one line saying what the sentence
    names that the image does not show ("I see no purple bowl"); the closed loop then refuses
    before the arm moves."""

    parsed: ParsedInstruction
    candidates: list[GroundedObject]
    destination: GroundedObject | None
    detections: list[dict[str, object]] = field(default_factory=list)
    absent: str | None = None


def select(
    scores: SceneScores,
    probs: torch.Tensor,
    classes: list[str],
    wants_destination: bool,
    single: bool = False,
    threshold: float = 0.5,
    min_detection: float = MIN_DETECTION,
    relation: tuple[str, str] | None = None,
    width: float = 256.0,
    bowl_word: tuple[str, str, np.ndarray | None, list[str]] | None = None,
    min_height: float | None = None,
    bottle_height: float | None = None,
) -> tuple[list[int], int | None]:
    """Candidate indices (bottles whose target score passes ``threshold``, best first) and the
    destination index. Only detections scoring at least ``min_detection`` (objectness x class
    probability) take part: the head's lower-scoring ones are kept for mAP, but on the
    validation scenes they are mostly clutter taken for a bottle. ``single``: the sentence
    refers to one bottle by a relation ("the bottle on the banana"), so only the best one is
    returned. ``relation`` ``(word, landmark class)``: that one is the best-scored bottle
    whose box fits the relation to the landmark's most confident box
    (:mod:`avgcli.grounding.relations`), where one fits, among the bottles scoring at least
    :data:`RELATION_FLOOR` (or ``min_detection`` where lower); ``width``: the image's, pixels.
    ``bowl_word`` ``(word, kind, rgb, colour words)``: the destination is the bowl the word
    picks out by hue or by position, where it can tell (:func:`relations.pick_destination`).
    ``min_height`` (metres): a bottle whose measured height above the table
    (``scores.heights``) is under it is flat clutter taken for a bottle and takes no part; a
    box without a measured height stays, and when no bottle would be left none is dropped
    (the depth, not the table, is then at fault). ``bottle_height`` (metres, with heights): the
    relation check also asks the heights whether a bottle stands on the landmark
    (:func:`avgcli.grounding.height.on_or_beside`)."""
    bottle, bowl = classes.index("bottle"), classes.index("bowl")
    sure = scores.det_scores >= min_detection
    bottles = scores.classes == bottle
    if min_height is not None and scores.heights is not None:
        tall = ~(scores.heights < min_height)  # NaN (unmeasured) stays
        if bool((bottles & sure & tall).any()):
            bottles = bottles & tall
    is_bottle = (bottles & sure).nonzero().flatten().tolist()
    ranked = sorted(is_bottle, key=lambda i: -float(probs[i, 0]))
    cands = [i for i in ranked if float(probs[i, 0]) > threshold] or ranked[:1]
    if single:
        cands = cands[:1]
    boxes = [(b[0], b[1], b[2], b[3]) for b in scores.boxes.tolist()]  # for the checks
    if relation is not None and relation[1] in classes:
        from avgcli.grounding.relations import pick_related

        lm = (scores.classes == classes.index(relation[1])).nonzero().flatten().tolist()
        lm_box = boxes[max(lm, key=lambda i: float(scores.det_scores[i]))] if lm else None
        floor = min(min_detection, RELATION_FLOOR)
        pool = (bottles & (scores.det_scores >= floor)).nonzero()
        pool_ranked = sorted(pool.flatten().tolist(), key=lambda i: -float(probs[i, 0]))
        hs = None if bottle_height is None or scores.heights is None else scores.heights.numpy()
        if hs is not None and bottle_height is not None:
            from avgcli.grounding.height import on_or_beside

            pool_ranked = on_or_beside(pool_ranked, boxes, hs, lm_box, relation[0], bottle_height)
        hit = pick_related(pool_ranked, boxes, lm_box, relation[0], width)
        if hit is None and lm_box is None and relation[0] == "on" and hs is not None:
            from avgcli.grounding.height import is_raised

            assert bottle_height is not None  # hs is only measured against one
            up = [i for i in pool_ranked if is_raised(hs[i], bottle_height)]
            hit = up[0] if up else None  # no landmark box: the best-scored raised bottle
        if hit is not None:
            cands = [hit]
    dest = None
    if wants_destination:
        bowls = ((scores.classes == bowl) & sure).nonzero().flatten().tolist()
        bowls = bowls or (scores.classes == bowl).nonzero().flatten().tolist()
        if bowls:
            dest = max(bowls, key=lambda i: float(probs[i, 1]))
        if bowls and bowl_word is not None:
            from avgcli.grounding.relations import pick_destination

            ranked_bowls = sorted(bowls, key=lambda i: -float(probs[i, 1]))
            word, kind, rgb, colours = bowl_word
            hit = pick_destination(ranked_bowls, boxes, word, kind, rgb, colours)
            if hit is not None:
                dest = hit
    return cands, dest


def select_parsed(
    scores: SceneScores,
    j: int,
    parsed: ParsedInstruction,
    cfg: GroundingConfig,
    rgb: np.ndarray | None,
    colours: list[str],
    relations: bool = True,
    threshold: float | None = None,
    min_detection: float | None = None,
) -> tuple[list[int], int | None]:
    """:func:`select` for expression ``j`` of a scored scene and its parse, as every caller
    runs it (the closed loop, ``eval-offline`` and the threshold choice after training, so
    that the thresholds are chosen for the rule that is then applied): the model's thresholds
    unless ``threshold`` / ``min_detection`` override them, the relation and bowl-word checks
    on the detected boxes where ``relations`` (``rgb`` the scene's ``(H, W, 3)`` image for the
    bowl colours; without it a colour word is left to the destination score), and with them
    the height check (the model's ``min_height``, where the scene was scored with its depth).
    Without the checks (the network alone, the paper's system) the model's own pair for that
    rule applies (``network_min_detection`` / ``network_target_threshold``) where it has one."""
    if not relations and cfg.network_min_detection is not None:
        threshold = cfg.network_target_threshold if threshold is None else threshold
        min_detection = cfg.network_min_detection if min_detection is None else min_detection
    return select(
        scores,
        scores.probs[j],
        cfg.classes,
        wants_destination=parsed.destination is not None,
        single=parsed.relation is not None,
        threshold=cfg.target_threshold if threshold is None else threshold,
        min_detection=cfg.min_detection if min_detection is None else min_detection,
        relation=(parsed.relation, parsed.landmark)
        if relations and parsed.relation and parsed.landmark
        else None,
        width=float(cfg.image_size),
        bowl_word=(parsed.destination, parsed.destination_kind, rgb, colours)
        if relations and parsed.destination and parsed.destination_kind
        else None,
        min_height=cfg.min_height if relations else None,
        bottle_height=cfg.bottle_height if relations else None,
    )


class Grounder:
    """A trained grounding model bound to a manifest (its words and camera)."""

    def __init__(
        self, net: GroundingNet, vocab: Vocab, manifest: Manifest, relations: bool = True
    ) -> None:
        self.net = net.eval()
        self.vocab = vocab
        self.manifest = manifest
        #: our checks on the detected boxes: a relational reference and the bowl word
        #: (relations.py), and a candidate bottle's height above the table (height.py)
        self.relations = relations

    def variant(self, relations: bool) -> Grounder:
        """The same network with the relation, bowl and height checks on or off (no weights
        copied)."""
        return Grounder(self.net, self.vocab, self.manifest, relations)

    @classmethod
    def load(cls, model_dir: Path, manifest: Manifest) -> Grounder:
        """Load ``model_dir`` (weights.pt, config.json, vocab.json).

        Raises:
            UsageError: the folder or one of its files is missing.
        """
        from avgcli.grounding.model_files import load_model

        model_dir = Path(model_dir)
        if not model_dir.is_dir():
            raise UsageError(
                f"no grounding model folder {model_dir}; train one with `avg train-grounding`"
            )
        net, vocab = load_model(model_dir)
        return cls(net.to(compute.current()), vocab, manifest)

    def _check(self, rgb: np.ndarray, depth: np.ndarray | None) -> None:
        s = self.net.cfg.image_size
        if not isinstance(rgb, np.ndarray) or rgb.shape != (s, s, 3) or rgb.dtype != np.uint8:
            shape = getattr(rgb, "shape", None)
            dtype = getattr(rgb, "dtype", None)
            raise UsageError(f"scene image must be ({s}, {s}, 3) uint8 RGB, got {shape} {dtype}")
        if depth is not None and depth.shape != (s, s):
            raise UsageError(f"depth image must be ({s}, {s}) metres, got {depth.shape}")

    def _object(
        self,
        scores: SceneScores,
        i: int,
        score: float,
        depth: np.ndarray | None,
        attention: torch.Tensor | None = None,
    ) -> GroundedObject:
        x0, y0, x1, y1 = (float(v) for v in scores.boxes[i])
        u, v = (x0 + x1) / 2, (y0 + y1) / 2
        pos = (float("nan"),) * 3
        if depth is not None and self.manifest.camera is not None:
            from avgcli.camera import pixel_to_robot

            h, w = depth.shape
            r0, r1 = int(np.clip(v - 2, 0, h - 1)), int(np.clip(v + 3, 1, h))
            c0, c1 = int(np.clip(u - 2, 0, w - 1)), int(np.clip(u + 3, 1, w))
            patch = depth[r0:r1, c0:c1]
            valid = patch[patch > 0]
            if valid.size:
                xyz = pixel_to_robot(self.manifest.camera, np.array([[u, v]]), np.median(valid))
                pos = tuple(float(c) for c in xyz[0])  # type: ignore[assignment]
        return GroundedObject(
            cls=self.net.cfg.classes[int(scores.classes[i])],
            box=(x0, y0, x1, y1),
            centre=(u, v),
            position=pos,  # type: ignore[arg-type]
            score=score,
            attention=None if attention is None else attention[i].mean(0).numpy(),
        )

    def ground(self, rgb: np.ndarray, depth: np.ndarray | None, text: str) -> Grounding:
        """Ground ``text`` in one scene. ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) metres.

        Raises:
            UsageError: wrong image size or channels, or a sentence with no known words.
        """
        self._check(rgb, depth)
        parsed = parse_instruction(text, self.manifest)
        img = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
        scores = score_scenes(self.net, self.vocab, img, [[text]], faint=True, depths=[depth])[0]
        return self.from_scores(scores, 0, parsed, depth, rgb)

    def from_scores(
        self,
        scores: SceneScores,
        j: int,
        parsed: ParsedInstruction,
        depth: np.ndarray | None,
        rgb: np.ndarray | None = None,
    ) -> Grounding:
        """The grounding of expression ``j`` of a scene scored already (:func:`score_scenes`),
        so that a split scored in batches is not scored again per instruction. With ``rgb``
        (the scene's image, for the bowl colours) it also says what the sentence names that
        the scene does not show (:func:`absent_message`)."""
        probs = scores.probs[j]
        cands, dest = select_parsed(
            scores, j, parsed, self.net.cfg, rgb, bowl_colours(self.manifest), self.relations
        )
        att = scores.attention[j] if scores.attention is not None else None
        classes = self.net.cfg.classes
        sure = (scores.det_scores >= self.net.cfg.min_detection).nonzero().flatten().tolist()
        colours = bowl_colours(self.manifest)
        absent = None if rgb is None else absent_message(rgb, scores, classes, parsed, colours)
        return Grounding(
            parsed=parsed,
            candidates=[self._object(scores, i, float(probs[i, 0]), depth, att) for i in cands],
            destination=None
            if dest is None
            else self._object(scores, dest, float(probs[dest, 1]), depth, att),
            detections=[
                {
                    "cls": classes[int(scores.classes[i])],
                    "box": [round(float(v), 2) for v in scores.boxes[i]],
                    "score": round(float(scores.det_scores[i]), 4),
                    "target": round(float(probs[i, 0]), 4),
                    "destination": round(float(probs[i, 1]), 4),
                }
                for i in sure
            ],
            absent=absent,
        )
