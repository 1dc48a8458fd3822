"""Adding a contents the manifest does not list yet (``avg record --object NAME --new-object``).

A lab enrols a filling of its own by recording a few takes of it; ``avg train-audio
--init-from MODEL`` then teaches an existing model the new class without the other contents
being recorded again (:mod:`avgcli.pipeline.train_audio`). The new contents is appended, so
the class indices of the known ones stay what they were and a model trained before keeps its
outputs.

The name is normalised (lower case, runs of spaces and hyphens to ``_``) and must not collide
with a known contents' name, display form or alias after the same normalisation.
"""

from __future__ import annotations

import re

from avgcli.errors import UsageError
from avgcli.manifest.schema import Content, Manifest

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def normalise(name: str) -> str:
    """``"Black Beans"`` -> ``"black_beans"``."""
    return re.sub(r"[\s\-]+", "_", name.strip().lower())


def check_new(m: Manifest, names: list[str]) -> list[str]:
    """The normalised names of ``names`` the manifest does not list, after checking each.

    Raises:
        UsageError: a name that is not a valid contents name, or collides with a known one.
    """
    known: dict[str, str] = {}
    for c in m.contents:
        for form in (c.name, c.display, c.plural, *c.aliases):
            known[normalise(form)] = c.name
    out: list[str] = []
    for raw in names:
        n = normalise(raw)
        if n in m.content_names:
            continue
        if not _NAME.match(n):
            raise UsageError(
                f"--object {raw!r}: a contents name is letters, digits and _ starting with a "
                f"letter (e.g. black_beans)"
            )
        if n in known:
            raise UsageError(
                f"--new-object {raw!r} collides with the known contents {known[n]!r} "
                "(same name after normalisation); record it as --object "
                f"{known[n]} or choose another name"
            )
        if n not in out:
            out.append(n)
    return out


def add_contents(m: Manifest, names: list[str]) -> list[Content]:
    """Append ``names`` (normalised, checked by :func:`check_new`) as granular contents."""
    added = []
    for n in names:
        display = n.replace("_", " ")
        c = Content(id=len(m.contents), name=n, display=display, plural=display)
        m.contents.append(c)
        added.append(c)
    return added
