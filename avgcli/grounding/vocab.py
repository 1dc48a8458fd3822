"""Word vocabulary of the language model: built from the training split, ``<unk>`` for the rest.

Tokens are lower-case runs of letters (``"Find the bottle, put it in the left bowl."`` ->
``find the bottle put it in the left bowl``). Index 0 is ``<pad>``, 1 is ``<unk>``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field

PAD, UNK = "<pad>", "<unk>"
_WORD = re.compile(r"[a-z]+")


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens of ``text`` (punctuation and digits dropped)."""
    return _WORD.findall(text.lower())


@dataclass
class Vocab:
    """Word -> index map. ``words[0] == "<pad>"``, ``words[1] == "<unk>"``."""

    words: list[str] = field(default_factory=lambda: [PAD, UNK])

    def __post_init__(self) -> None:
        self.index = {w: i for i, w in enumerate(self.words)}

    @classmethod
    def build(cls, texts: Iterable[str]) -> Vocab:
        """A vocabulary of every word in ``texts``, sorted for determinism."""
        seen = sorted({w for t in texts for w in tokenize(t)})
        return cls([PAD, UNK, *seen])

    def __len__(self) -> int:
        return len(self.words)

    def encode(self, text: str) -> list[int]:
        """Word indices of ``text``; unknown words map to ``<unk>`` (1)."""
        return [self.index.get(w, 1) for w in tokenize(text)]

    def known(self, text: str) -> int:
        """How many words of ``text`` are in the vocabulary."""
        return sum(1 for w in tokenize(text) if w in self.index)

    def to_json(self) -> list[str]:
        return list(self.words)

    @classmethod
    def from_json(cls, words: list[str]) -> Vocab:
        return cls(list(words))
