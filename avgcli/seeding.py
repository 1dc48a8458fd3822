"""Deterministic seeds derived from names, so that every take and scene is reproducible."""

from __future__ import annotations

import hashlib


def stable_seed(*parts: object) -> int:
    """A 63-bit seed from any printable parts, stable across runs, machines and Python versions.

    >>> stable_seed(0, "hawthorn", 3) == stable_seed(0, "hawthorn", 3)
    True
    """
    digest = hashlib.blake2b("\x1f".join(map(str, parts)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") >> 1
