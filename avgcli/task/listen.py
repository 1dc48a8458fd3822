"""How the robot listens to a held bottle: the paper's four actions, or fewer chosen actively.

Three policies answer one question about a held bottle — *does it hold the referred
contents?* — and say which sound-making actions they spent:

* ``audio-visual`` (the paper): perform yaw, roll, pitch and shake, classify each clip, and
  decide the contents by the manifest's rule (majority vote, or posterior fusion).
* ``active`` (beyond the paper): keep a belief over the contents; before each action, pick the
  one with the largest expected information gain about "target or not", given the classifier's
  per-action confusion matrix; stop as soon as P(target) or P(not target) reaches the
  confidence, or the budget of ``max_actions`` is spent (an action may be performed again
  when the budget exceeds the four: a second shake hears new grains). The model's posteriors
  are calibrated by a temperature fitted on the validation split before they enter the belief.
* ``no-audio`` (the paper's baseline): no sound at all; the task logic picks at random.

Equations of the active policy, for a belief ``b`` over contents ``c`` and an action ``a``
whose classifier output ``j`` follows the confusion matrix ``C_a[c, j] = P(j | c, a)``:

    P(j)       = sum_c b(c) C_a[c, j]
    b'_j(c)    ∝ b(c) C_a[c, j]
    EIG(a)     = H2(b(T)) - sum_j P(j) H2(b'_j(T))        (T = the target contents)

where ``H2`` is the binary entropy of "target or not". After a clip ``x`` of action ``a``:

    b(c)      <- b(c) p_T(c | x),   p_T(c | x) ∝ p(c | x)^(1/T)      (then normalised)

Budget: at most ``N = max_actions`` clips per bottle, no action more than ``ceil(N / 4)``
times (so a larger budget spreads over the actions before it repeats one).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

PerformFn = Callable[[str], np.ndarray]  # action name -> mono float32 samples
#: (clips of one bottle, the actions that made them) -> do they fit none of the known contents?
UnknownCheck = Callable[[list[np.ndarray], list[str]], bool]


class ClipClassifier(Protocol):
    """What the listening policies need from the audio model."""

    classes: list[str]

    def predict_proba(self, clips: list[np.ndarray], sample_rate: int) -> np.ndarray:
        """Class posteriors of shape ``(len(clips), len(classes))``."""
        ...


@dataclass
class Heard:
    """The outcome of listening to one bottle."""

    decided: str | None  # contents the robot believes, None when it did not listen
    is_target: bool | None  # the answer to "does it hold the referred contents?"
    actions: list[str] = field(default_factory=list)
    posteriors: list[list[float]] = field(default_factory=list)  # per clip
    p_target: float | None = None
    prior_target: float | None = None  # P(target) before the first clip (active policy)
    beliefs: list[list[float]] = field(default_factory=list)  # active: belief after each clip
    gains: list[dict[str, float]] = field(default_factory=list)  # active: EIG before each action
    #: the clips fit none of the known contents (avgcli.audio.unknown): not placed, put back
    unknown: bool = False

    def likelihood_ratio(self) -> float | None:
        """What the clips said about "target": posterior odds / prior odds (``None`` when
        the policy kept no belief)."""
        if self.p_target is None or self.prior_target is None:
            return None
        return _odds(self.p_target) / _odds(self.prior_target)


def _odds(p: float) -> float:
    p = min(max(p, 1e-9), 1 - 1e-9)
    return p / (1 - p)


def existence_prior(ratios: list[float], unexamined: int) -> float:
    """P(the next bottle holds the target) under the existence premise.

    "Find the bottle with the hawthorn" presupposes one such bottle among the candidates,
    each equally likely a priori. The bottles put back so far have likelihood ratios
    ``ratios`` (posterior odds / prior odds of "target"), each one not yet examined ratio 1:

        P(next is target) = 1 / (sum_i LR_i + n_unexamined)

    so after a confident rejection the remaining bottles become more likely.
    """
    return 1.0 / (float(sum(ratios)) + max(1, unexamined))


def classification_prior(ratios: list[float], unexamined: int, n_classes: int) -> float:
    """P(the next bottle holds the target) for "put every bottle with the hawthorn in the
    left bowl", which presupposes at least one holder among the candidates.

    A priori each bottle holds any of the ``n_classes`` contents equally likely, independently
    (``q = 1 / n_classes``). The bottles heard so far have likelihood ratios ``ratios``, so
    their own probabilities are ``q_i = q LR_i / (q LR_i + 1 - q)``; ``unexamined`` bottles
    (this one included) are still at ``q``. Given at least one holder:

        P(next is target) = q / (1 - prod_i (1 - q_i) (1 - q)^unexamined)

    (five bottles: 0.24 for the first, not 1/12; after four confident rejections the last one
    is nearly certain).
    """
    q = 1.0 / n_classes
    none = (1 - q) ** max(1, unexamined)
    for lr in ratios:
        none *= 1 - q * lr / (q * lr + 1 - q)
    return float(min(q / max(1 - none, 1e-12), 1 - 1e-6))


#: An exploratory question ("is there hawthorn in the bottle on the banana?") starts at
#: P(yes) = 1/2: nothing but the question speaks for either answer.
QUESTION_PRIOR = 0.5


def binary_entropy(p: float | np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), 1e-12, 1 - 1e-12)
    return -(p * np.log2(p) + (1 - p) * np.log2(1 - p))


def decide_contents(posteriors: np.ndarray, method: str) -> int:
    """Class index from per-clip posteriors ``(n_clips, n_classes)``.

    ``vote``: the most frequent per-clip argmax (ties to the higher summed posterior);
    ``fusion``: argmax of the summed log-posteriors.
    """
    if method == "fusion":
        return int(np.argmax(np.log(np.clip(posteriors, 1e-9, 1)).sum(axis=0)))
    votes = np.bincount(posteriors.argmax(axis=1), minlength=posteriors.shape[1]).astype(float)
    votes += 1e-3 * posteriors.sum(axis=0)  # break ties by confidence
    return int(np.argmax(votes))


class FullListen:
    """The paper: all actions, then vote (or fuse) over their clips."""

    name = "audio-visual"

    def __init__(
        self, classifier: ClipClassifier, actions: list[str], sample_rate: int, method: str
    ) -> None:
        self.classifier, self.actions, self.sr, self.method = (
            classifier,
            actions,
            sample_rate,
            method,
        )

    def listen(self, perform: PerformFn, target: str, prior_target: float | None = None) -> Heard:
        """All actions; ``prior_target`` is ignored (the paper decides from the clips alone)."""
        clips = [perform(a) for a in self.actions]
        post = self.classifier.predict_proba(clips, self.sr)
        k = decide_contents(post, self.method)
        decided = self.classifier.classes[k]
        return Heard(decided, decided == target, list(self.actions), post.round(4).tolist())


class ActiveListen:
    """Expected-information-gain action selection with a confidence stop and a budget (see the
    module docstring)."""

    name = "active"

    def __init__(
        self,
        classifier: ClipClassifier,
        actions: list[str],
        sample_rate: int,
        confusions: dict[str, np.ndarray],
        threshold: float = 0.95,
        prior: np.ndarray | None = None,
        update: str = "posterior",
        temperature: float = 1.0,
        max_actions: int | None = None,
        scene_rules: bool = True,
        unknown: UnknownCheck | None = None,
    ) -> None:
        missing = [a for a in actions if a not in confusions]
        if missing:
            raise ValueError(f"no confusion matrix for action(s) {missing}")
        if not 0.5 < threshold < 1.0:
            raise ValueError(f"confidence {threshold} is not in (0.5, 1)")
        if temperature <= 0:
            raise ValueError(f"temperature {temperature} is not positive")
        self.classifier, self.actions, self.sr = classifier, actions, sample_rate
        n = len(classifier.classes)
        self.confusions = {a: _smooth(np.asarray(confusions[a], float)) for a in actions}
        self.threshold = threshold
        if update not in ("posterior", "confusion"):
            raise ValueError(f"update={update!r}; use posterior or confusion")
        self.update = update
        self.prior = np.full(n, 1.0 / n) if prior is None else np.asarray(prior, float)
        self.temperature = float(temperature)
        self.max_actions = len(actions) if max_actions is None else int(max_actions)
        if self.max_actions < 1:
            raise ValueError(f"max_actions {max_actions} is below 1")
        #: how often one action may be performed on one bottle
        self.per_action = math.ceil(self.max_actions / len(actions))
        #: the task logic may use what the instruction implies about the table (episode.py)
        self.scene_rules = scene_rules
        #: a bottle about to be taken whose clips fit no known contents is called unknown
        self.unknown = unknown

    def expected_gain(self, belief: np.ndarray, action: str, t: int) -> float:
        c = self.confusions[action]
        p_j = belief @ c  # (n_outputs,)
        post = belief[:, None] * c  # (n_classes, n_outputs), unnormalised b'_j
        p_t_given_j = post[t] / np.clip(post.sum(axis=0), 1e-12, None)
        return float(binary_entropy(belief[t]) - (p_j * binary_entropy(p_t_given_j)).sum())

    def calibrated(self, post: np.ndarray) -> np.ndarray:
        """The model's posterior ``(n_classes,)`` at the calibration temperature."""
        if self.temperature == 1.0:
            return post
        z = np.log(np.clip(post, 1e-12, None)) / self.temperature
        e = np.exp(z - z.max())
        return e / e.sum()

    def listen(self, perform: PerformFn, target: str, prior_target: float | None = None) -> Heard:
        """Listen until sure or out of budget; ``prior_target`` (optional) is P(target) before
        the first clip, e.g. :func:`existence_prior`; the other contents share the rest in the
        ratio of :attr:`prior`."""
        t = self.classifier.classes.index(target)
        belief = self.prior.copy()
        if prior_target is not None:
            rest = np.delete(belief, t)
            belief = belief * (1 - prior_target) / max(rest.sum(), 1e-12)
            belief[t] = prior_target
        p0 = float(belief[t])
        done: list[str] = []
        heard: list[np.ndarray] = []

        def doubtful() -> bool:  # only asked of a bottle about to be taken
            return self.unknown is not None and self.unknown(heard, done)

        posts: list[list[float]] = []
        beliefs: list[list[float]] = []
        eigs: list[dict[str, float]] = []
        while len(done) < self.max_actions:
            left = [a for a in self.actions if done.count(a) < self.per_action]
            gains = [self.expected_gain(belief, a, t) for a in left]
            eigs.append({a: round(g, 5) for a, g in zip(left, gains, strict=True)})
            action = left[int(np.argmax(gains))]
            clip = perform(action)
            post = self.classifier.predict_proba([clip], self.sr)[0]
            heard.append(clip)
            done.append(action)
            posts.append(post.round(4).tolist())
            if self.update == "posterior":
                # The model's posterior over a uniform training prior is a likelihood ratio;
                # over four clips at T = 1 this is exactly posterior fusion.
                belief = belief * np.clip(self.calibrated(post), 1e-6, None)
            else:
                belief = belief * self.confusions[action][:, int(np.argmax(post))]
            belief /= belief.sum()
            beliefs.append(belief.round(4).tolist())
            if belief[t] <= 1 - self.threshold:
                break
            if belief[t] >= self.threshold and not doubtful():
                break  # sure it is the target; a doubtful sound listens on while budget lasts
        # The answer is the belief's arg-max, as the paper's rule decides: after an early stop
        # it agrees with the threshold (P(target) >= thr > 0.5, or <= 1 - thr < 1 / n), and
        # after all four actions it is exactly posterior fusion. "P(target) >= 0.5" instead
        # turned away true targets that fusion would have taken (12 classes: the arg-max
        # can sit well below 0.5).
        decided = self.classifier.classes[int(np.argmax(belief))]
        if decided == target and doubtful():
            return Heard(
                "unknown", False, done, posts, float(belief[t]), p0, beliefs, eigs, unknown=True
            )
        return Heard(decided, decided == target, done, posts, float(belief[t]), p0, beliefs, eigs)


class NoAudio:
    """The baseline: hears nothing; the task logic chooses at random."""

    name = "no-audio"

    def listen(self, perform: PerformFn, target: str, prior_target: float | None = None) -> Heard:
        return Heard(None, None)


ListenPolicy = FullListen | ActiveListen | NoAudio


def _smooth(c: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Row-normalised confusion counts with add-alpha smoothing (no zero likelihoods)."""
    c = c + alpha
    return c / c.sum(axis=1, keepdims=True)
