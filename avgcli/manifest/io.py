"""Reading, validating and atomically writing ``manifest.json``, and the :class:`Dataset` handle."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from pydantic import ValidationError

from avgcli import __version__
from avgcli.errors import ManifestError
from avgcli.fsio import atomic_write_text, file_lock, resolve_inside
from avgcli.manifest.schema import Manifest

MANIFEST_NAME = "manifest.json"
LOCK_NAME = ".manifest.lock"
PAPER_DATASET = "datasets/paper"
#: A file in a data set folder that makes avg refuse to write its manifest: the shipped
#: protocol (``datasets/paper``) is tracked by git and must stay as it was checked out.
READ_ONLY_NAME = "READ_ONLY"
#: Environment variable naming the data set a command uses when it gets no ``--dataset``.
DATASET_ENV = "AVG_DATASET"
#: A file (relative to the working directory, git-ignored) that ``make demo`` leaves, naming
#: the data set it built; the default after ``$AVG_DATASET``.
DEFAULT_MARKER = "datasets/.default"


def default_dataset() -> Path:
    """The data set a command uses without ``--dataset``: ``$AVG_DATASET``, else the folder
    named in ``datasets/.default`` (left by ``make demo``), else ``datasets/paper``."""
    env = os.environ.get(DATASET_ENV, "").strip()
    if env:
        return Path(env)
    marker = Path(DEFAULT_MARKER)
    try:
        named = marker.read_text(encoding="utf-8").strip() if marker.is_file() else ""
    except (OSError, UnicodeDecodeError):
        named = ""
    return Path(named) if named else Path(PAPER_DATASET)


def check_writable(folder: Path) -> None:
    """Refuse to change a read-only data set (the tracked protocol), before any work is done.

    Raises:
        ManifestError: ``folder`` holds a ``READ_ONLY`` file; says how to make a data set.
    """
    if (folder / READ_ONLY_NAME).exists():
        raise ManifestError(
            f"{folder} is the paper's protocol, kept unchanged ({READ_ONLY_NAME}); make a data "
            f"set of your own with `avg init datasets/mine --from {folder}` (or `make demo`), "
            f"then pass -d datasets/mine or set {DATASET_ENV}"
        )


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def format_validation_error(err: ValidationError) -> str:
    """The first problem of a pydantic error as ``path.to[2].field: message``."""
    first = err.errors()[0]
    msg = first["msg"]
    msg = msg.removeprefix("Value error, ")
    # pydantic phrases bounds as "Input should be greater than 0"; say it shorter.
    msg = msg.replace("Input should be greater than or equal to", "must be >=")
    msg = msg.replace("Input should be greater than", "must be >")
    msg = msg.replace("Input should be less than or equal to", "must be <=")
    msg = msg.replace("Input should be less than", "must be <")
    msg = msg.replace("Extra inputs are not permitted", "unknown field")
    msg = msg.replace("Field required", "missing")
    return f"{_loc(tuple(first['loc']))}: {msg}"


def parse_manifest(text: str, source: str = "manifest") -> Manifest:
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as e:
        raise ManifestError(
            f"{source} is not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})"
        ) from e
    try:
        return Manifest.model_validate(raw)
    except ValidationError as e:
        raise ManifestError(f"{source}: {format_validation_error(e)}") from e


def load_manifest(folder: Path) -> Manifest:
    """Load and validate ``folder/manifest.json``.

    Raises:
        ManifestError: no manifest (with how to start one), bad JSON, or the first invalid field.
    """
    path = folder / MANIFEST_NAME
    if not path.is_file():
        if not folder.exists():
            what = f"data set folder {folder} does not exist"
        else:
            what = f"{folder} has no {MANIFEST_NAME}"
        raise ManifestError(
            f"{what}; start one from the paper's protocol with "
            f"`avg init {folder} --from {PAPER_DATASET}` (or pass --dataset)"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ManifestError(f"cannot read {path}: {e}") from e
    return parse_manifest(text, str(path))


def git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def save_manifest(folder: Path, manifest: Manifest) -> None:
    """Validate and write ``folder/manifest.json`` atomically, stamping provenance.

    Raises:
        ManifestError: the folder is read-only (:func:`check_writable`).
    """
    check_writable(folder)
    manifest.provenance.updated = datetime.now(UTC)
    manifest.provenance.avg_version = __version__
    manifest.provenance.git_revision = git_revision() or manifest.provenance.git_revision
    manifest.provenance.host = platform.node() or None
    # Round-trip through validation so that nothing invalid is ever written.
    text = manifest.model_dump_json(indent=2)
    Manifest.model_validate_json(text)
    atomic_write_text(folder / MANIFEST_NAME, text + "\n")


@dataclass
class Dataset:
    """A data set folder and its manifest. Paths in the manifest resolve against ``root``."""

    root: Path
    manifest: Manifest

    @classmethod
    def open(cls, folder: Path | str) -> Dataset:
        root = Path(folder)
        return cls(root=root, manifest=load_manifest(root))

    def path(self, rel: str) -> Path:
        """Absolute path of a manifest path, refusing paths that leave the folder."""
        return resolve_inside(self.root, rel)

    def rel(self, path: Path) -> str:
        """Manifest (POSIX, relative) form of a path inside the folder."""
        return path.resolve().relative_to(self.root.resolve()).as_posix()

    def save(self) -> None:
        """Write the in-memory manifest as it is (use :meth:`transaction` to merge)."""
        with manifest_lock(self.root):
            save_manifest(self.root, self.manifest)

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Manifest]:
        """Read-modify-write of ``manifest.json`` under an exclusive lock.

        Yields the manifest *as it is on disk now* (another command may have saved since this
        one opened it), which the body changes; it is saved on a normal exit and becomes
        :attr:`manifest`. Two commands working on one data set at once (``record --all``
        beside ``record --scene``, ``train-audio`` beside ``train-grounding``) therefore never
        drop each other's entries. A folder without a manifest yet keeps the in-memory one.
        """
        with manifest_lock(self.root):
            if (self.root / MANIFEST_NAME).exists():
                self.manifest = load_manifest(self.root)
            yield self.manifest
            save_manifest(self.root, self.manifest)


def manifest_lock(folder: Path) -> contextlib.AbstractContextManager[None]:
    """An exclusive advisory lock on ``folder/.manifest.lock`` (see :func:`file_lock`)."""
    return file_lock(folder / LOCK_NAME)
