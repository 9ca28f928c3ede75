"""Writing a result file under a temporary name and renaming it into place.

A process killed while writing `DIR/NAME` leaves `DIR/NAME.partial`, never a cut `DIR/NAME`:
whoever reads NAME reads a whole file or none. (A rename survives a killed process; no fsync is
made, so a power cut is not covered.) Here in agents/ because the vessel processes, the observer
and the launcher all write results this way.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PARTIAL = ".partial"


def partial_path(path: Path) -> Path:
    """Where `path` is written before it is renamed into place."""
    return path.with_name(path.name + PARTIAL)


def commit(path: Path) -> None:
    """Rename the finished partial file of `path` into place (atomic on one file system)."""
    os.replace(partial_path(path), path)


def discard(path: Path) -> None:
    """Remove an unfinished partial file of `path`, if there is one."""
    partial_path(path).unlink(missing_ok=True)


@contextmanager
def writing(path: Path) -> Iterator[Path]:
    """Yield the partial path to write; on success rename it to `path`, on an exception drop
    it (the exception goes on)."""
    try:
        yield partial_path(path)
    except BaseException:
        discard(path)
        raise
    commit(path)


def write_text(path: Path, text: str) -> None:
    with writing(path) as partial:
        partial.write_text(text)


def copy_file(source: Path, path: Path) -> None:
    with writing(path) as partial:
        partial.write_bytes(source.read_bytes())
