"""Waveform augmentation with the arm's own ego-noise.

The ``lab`` difficulty is the arm: its motor, gears and the room are about as loud as the
contents, and the noise level changes from session to session (±5 dB in the simulator).
An empty bottle moved through an action records exactly that noise (plus a grip creak some
45 dB lower), and every data set of the paper's protocol has 12 empty-bottle takes in its
training split. So a training clip can be made *harder, yet still correctly labelled* by
adding an empty-bottle recording of the same action on top of it:

    y_aug = y + g · roll(n, s)        g ~ U(gain_min, gain_max), |s| ≤ max_shift_s

with ``n`` an empty-bottle clip of the same action (another take), ``roll`` a circular shift
of ``s`` seconds (the motion's lead-in varies by about that much between takes) and ``g`` the
mixing gain. With g in 0.5–1.2 the clip's noise power grows by 1–3.4 dB: the same contents
heard in a louder session. The empty class itself gains new, louder empty clips.

Nothing here knows the simulator: a lab with a real arm gets the same augmentation from its
own empty-bottle recordings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NoiseMix:
    """How many noisy copies to make of every training clip, and how loud."""

    copies: int = 2
    gain_min: float = 0.5
    gain_max: float = 1.2
    max_shift_s: float = 0.1


def mix_ego_noise(
    waves: list[np.ndarray],
    actions: np.ndarray,
    clips: np.ndarray,
    noise_clips: np.ndarray,
    mix: NoiseMix,
    sample_rate: int,
    rng: np.random.Generator,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Noisy copies of some clips, each with an ego-noise recording of its own action added.

    Parameters
    ----------
    waves : list of np.ndarray
        Every clip of the data set, each ``(n_samples,)`` float32 at ``sample_rate``.
    actions : np.ndarray
        ``(len(waves),)`` int action index of every clip.
    clips : np.ndarray
        Indices of the clips to copy (the training split).
    noise_clips : np.ndarray
        Indices of the noise recordings (the training split's empty-bottle clips).
    mix : NoiseMix
        Copies per clip, gain range and the largest circular shift, in seconds.
    sample_rate : int
        Hz.
    rng : np.random.Generator
        Draws the noise clip, the shift and the gain: same state, same copies.

    Returns
    -------
    (list of np.ndarray, np.ndarray)
        The copies (``mix.copies`` per clip with noise of its action, each as long as its
        source clip, float32) and ``(n_copies,)`` int64, the source clip index of each.
        A clip is copied only when a noise recording of its action other than itself exists.
    """
    by_action = {int(a): noise_clips[actions[noise_clips] == a] for a in np.unique(actions)}
    max_shift = round(mix.max_shift_s * sample_rate)
    out: list[np.ndarray] = []
    owner: list[int] = []
    for c in clips.tolist():
        pool = by_action.get(int(actions[c]), noise_clips[:0])
        pool = pool[pool != c]
        if len(pool) == 0:
            continue
        y = waves[c]
        for _ in range(mix.copies):
            n = waves[int(rng.choice(pool))]
            n = np.resize(n, len(y)) if len(n) < len(y) else n[: len(y)]  # repeat if short
            shift = int(rng.integers(-max_shift, max_shift + 1)) if max_shift else 0
            g = float(rng.uniform(mix.gain_min, mix.gain_max))
            out.append((y + g * np.roll(n, shift)).astype(np.float32))
            owner.append(c)
    return out, np.asarray(owner, dtype=np.int64)
