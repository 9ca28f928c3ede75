"""Reading a recording back with Rerun's own reader."""

from __future__ import annotations

import subprocess
import warnings
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def chunks(rrd: Path) -> Iterator[Any]:
    """Every chunk of the recording, in the file's order. The observer writes its recording
    without Rerun's footer (observer/rerun_log.py, open_recording): the reader's warning that
    a file has none says nothing here."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(rrd)
    yield from reader.stream()


def temporal_rows(rrd: Path) -> Counter[str]:
    """Rows per entity path over the recording's temporal (non-static) chunks."""
    rows: Counter[str] = Counter()
    for chunk in chunks(rrd):
        if not chunk.is_static:
            rows[str(chunk.entity_path)] += chunk.num_rows
    return rows


def static_entities(rrd: Path) -> set[str]:
    return {str(c.entity_path) for c in chunks(rrd) if c.is_static}


def temporal_values(rrd: Path, entity: str, component: str) -> list[tuple[int, Any]]:
    """(step, value) of every temporal row of `entity`'s `component` (e.g. "Scalars:scalars"),
    in step order."""
    out = []
    for chunk in chunks(rrd):
        if chunk.is_static or str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if component not in names:  # e.g. a Clear's chunk
            continue
        steps = batch.column(names.index("step")).to_pylist()
        values = batch.column(names.index(component)).to_pylist()
        out += [(s, v) for s, v in zip(steps, values, strict=True) if v is not None]
    return sorted(out, key=lambda sv: sv[0])


def verify(rrd: Path, footer: bool = True) -> subprocess.CompletedProcess[str]:
    """`rerun rrd verify FILE`, with the viewer binary that rerun-sdk ships; `footer`: that
    the file ends with Rerun's footer too (the observer writes none)."""
    from flotilla.launch.viewing.viewer import rerun_executable

    args = [] if footer else ["--check-footers", "false"]
    return subprocess.run([rerun_executable(), "rrd", "verify", *args, str(rrd)],
                          capture_output=True, text=True, timeout=120)
