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


# -- feature-space augmentation of normalised units (one per training step) ----------------
def augment_mfcc(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Feature-space augmentation on normalised MFCC frames ``(n_frames, n_features)``.

    A random contiguous crop (70-100 % of the frames), a random gain (a shift of the
    energy coefficient c0), a little frame noise.
    """
    n = len(x)
    if n > 8:
        keep = int(rng.integers(int(0.7 * n), n + 1))
        start = int(rng.integers(0, n - keep + 1))
        x = x[start : start + keep]
    x = x.copy()
    x[:, 0] += rng.normal(0.0, 0.3)
    x += rng.normal(0.0, 0.05, size=x.shape).astype(np.float32)
    return x


def augment_spectrogram(x: np.ndarray, rng: np.random.Generator, maps: int) -> np.ndarray:
    """Augmentation of normalised log-mel frames ``(n_frames, maps * n_mels)``.

    A circular time shift of up to 10 frames (150 ms at the paper's hop), one band mask of
    0-7 mel bands on every map (set to the training mean, 0), and a random gain (a shift of
    the whole first map, the dB spectrogram, by N(0, 0.3) standard deviations).
    """
    n_mels = x.shape[1] // maps
    x = np.roll(x, int(rng.integers(-10, 11)), axis=0).copy()
    f0 = int(rng.integers(0, max(1, n_mels - 8)))
    width = int(rng.integers(0, 8))
    for m in range(maps):
        x[:, m * n_mels + f0 : m * n_mels + f0 + width] = 0.0
    x[:, :n_mels] += np.float32(rng.normal(0.0, 0.3))
    return x
