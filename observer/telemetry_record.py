"""Telemetry (observer.telemetry_columns) into records of the fleet (common.results.record).

RecordBuilder keeps the last given message of each vessel and step, and scatters what it keeps
into the record's (step x vessel) arrays. The runtime figures are put in here, from the link
ages as TelemetryColumns gives them (one entry an age): RecordBuilder would take them as a matrix
of messages by links, which at a hundred vessels was a tenth of the observer's CPU and grows as
the square of the fleet. To know which message it kept where, the builder is handed each
message's index in place of its time (a column it keeps as given); the time is put back after.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace

import numpy as np

from flotilla.common.results.record import RecordBuilder, RunRecord, Runtime, Track
from flotilla.observer.telemetry_columns import Telemetry


class TelemetryRecords:
    """Records of `vessels`, with the runtime figures of `links`, from telemetry."""

    def __init__(self, vessels: Iterable[int], links: Sequence[tuple[int, int]]) -> None:
        self.builder = RecordBuilder(vessels)
        self.links = tuple(links)

    @property
    def vessels(self) -> tuple[int, ...]:
        return self.builder.vessels

    @property
    def ignored(self) -> int:
        """Messages of vessels outside the fleet, left out."""
        return self.builder.ignored

    def record(self, tel: Telemetry) -> RunRecord:
        cols = tel.columns
        n = len(cols.step)
        self.builder.add_columns(replace(cols, t=np.arange(n, dtype=np.float64)))
        rec = self.builder.take()
        tr = rec.track
        r, c = np.nonzero(tr.present)
        kept = tr.t[r, c].astype(np.int64)  # the message kept at (r, c)
        t = np.full(tr.t.shape, np.nan)
        t[r, c] = cols.t[kept]
        misses = np.full(tr.t.shape, -1, dtype=np.int64)
        misses[r, c] = tel.deadline_misses[kept]
        send_hz = np.full(tr.t.shape, np.nan)
        send_hz[r, c] = tel.send_hz[kept]
        row = np.full(n, -1, dtype=np.int64)
        row[kept] = r
        at = row[tel.age_message]  # -1: a message not kept
        given = at >= 0
        ages = np.full((len(tr.steps), len(self.links)), np.nan)
        ages[at[given], tel.age_link[given]] = tel.age_s[given]
        track = Track(tr.vessels, tr.steps, tr.present, t, tr.pose)
        runtime = Runtime(self.links, misses, ages, send_hz)
        return RunRecord(track, rec.nu, rec.diagnostics, rec.law, runtime)
