"""A run as columns: every vessel's messages as numpy arrays indexed [row, vessel].

Every result of a run (trajectory.csv, the metrics, the Rerun recording) is computed from these
arrays, never from one Python object per message: at a thousand vessels a run has millions of
messages, and per-message work after the run cost several times the simulation itself.

A record holds any set of steps, in ascending order (row r is step `steps[r]`); column c is
vessel `vessels[c]`; `present[r, c]` says whether that vessel's message of that step is in
the record (a realtime run may lose some, a block of a live run holds what has arrived).
Records are built from messages by RecordBuilder, a block at a time, and merged by `merge`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from itertools import chain
from operator import itemgetter

import numpy as np

from flotilla.common.formation.graph import LEADER
from flotilla.common.wire.messages import LAWS, Diagnostics, RuntimeInfo, StateMessage

# law codes are indices into LAWS (0 sliding, 1 hybrid, 2 hold, 3 down, 4 late); NO_LAW: a
# message without controller diagnostics (the leader's)
LAW_CODE = {law: i for i, law in enumerate(LAWS)}
NO_LAW = -1
# what the safety filter did (common.safety.filter): its change to each input, its status and
# the contact its tightest constraint was for (messages.Diagnostics)
SAFETY = ("safety_tau1", "safety_tau2", "safety_status", "safety_contact")
# the floats of messages.Diagnostics, in its order (its law is a column of its own)
DIAGNOSTICS = (
    "tau1", "tau2", "z1", "z2", "z3", "s", "current_x", "current_y", "crab", "crab_rate",
    "crab_accel", *SAFETY,
)
_ND = len(DIAGNOSTICS)
_NO_DIAGNOSTICS = (np.nan,) * len(DIAGNOSTICS)


@dataclass(frozen=True, eq=False)
class Track:
    """Where every vessel was at every step of the record: all the formation metrics need."""

    vessels: tuple[int, ...]
    steps: np.ndarray  # (S,) int64, ascending, distinct
    present: np.ndarray  # (S, V) bool
    t: np.ndarray  # (S, V) float64, NaN where absent
    pose: np.ndarray  # (S, V, 3) x, y, theta

    @classmethod
    def empty(cls, vessels: tuple[int, ...]) -> Track:
        shape = (0, len(vessels))
        return cls(
            vessels,
            np.zeros(0, dtype=np.int64),
            np.zeros(shape, dtype=bool),
            np.zeros(shape),
            np.zeros((*shape, 3)),
        )

    @cached_property
    def column(self) -> dict[int, int]:
        """vessel id -> its column"""
        return {v: i for i, v in enumerate(self.vessels)}

    def hulls(self, real_leader: bool = False) -> Track:
        """The track of the vessels that have hulls: the virtual leader (vessel 0) is a moving
        reference, not a hull, so it comes close to no one (docs/safety.md); a real leader
        (`real_leader`, [leader] kind = "vessel") is one, and stays."""
        keep = [i for i, v in enumerate(self.vessels) if real_leader or v != LEADER]
        if len(keep) == len(self.vessels):
            return self
        return Track(tuple(self.vessels[i] for i in keep), self.steps, self.present[:, keep],
                     self.t[:, keep], self.pose[:, keep])


@dataclass(frozen=True, eq=False)
class Runtime:
    """Realtime figures the vessels reported: deadline misses so far, per link (follower,
    neighbour) the age of the neighbour message the follower used, and the rate each vessel
    sent its state at (messages.RuntimeInfo.send_hz)."""

    links: tuple[tuple[int, int], ...]
    deadline_misses: np.ndarray  # (S, V) int64, -1 where absent
    link_age_s: np.ndarray  # (S, L) float64, NaN where absent
    send_hz: np.ndarray  # (S, V) float64 (Hz), NaN where absent


@dataclass(frozen=True, eq=False)
class RunRecord:
    track: Track
    nu: np.ndarray  # (S, V, 3) vx, vy, omega
    diagnostics: np.ndarray  # (S, V, len(DIAGNOSTICS)), NaN where the message had none
    law: np.ndarray  # (S, V) int8 law code, NO_LAW where the message had no diagnostics
    runtime: Runtime | None = None

    @property
    def vessels(self) -> tuple[int, ...]:
        return self.track.vessels

    @property
    def steps(self) -> np.ndarray:
        return self.track.steps

    @property
    def present(self) -> np.ndarray:
        return self.track.present

    def __len__(self) -> int:
        """The number of messages in the record."""
        return int(self.track.present.sum())

    @classmethod
    def empty(cls, vessels: tuple[int, ...]) -> RunRecord:
        shape = (0, len(vessels))
        return cls(
            Track.empty(vessels),
            np.zeros((*shape, 3)),
            np.zeros((*shape, _ND)),
            np.zeros(shape, dtype=np.int8),
        )


@dataclass(frozen=True, eq=False)
class Columns:
    """Messages as flat columns, one entry per message, in any order (RecordBuilder's input)."""

    step: np.ndarray  # (n,) int64
    vessel: np.ndarray  # (n,) int64
    t: np.ndarray  # (n,)
    pose: np.ndarray  # (n, 3)
    nu: np.ndarray  # (n, 3)
    diagnostics: np.ndarray  # (n, len(DIAGNOSTICS))
    law: np.ndarray  # (n,) int8
    deadline_misses: np.ndarray | None = None  # (n,) int64, -1 where absent
    link_age_s: np.ndarray | None = None  # (n, L), NaN where absent
    send_hz: np.ndarray | None = None  # (n,), NaN where absent


def message_columns(msgs: Sequence[StateMessage], links: Links | None = None) -> Columns:
    """The columns of `msgs`; with `links`, the runtime figures too."""
    # C-level iteration (itemgetter, chain, fromiter): this runs for every message a live
    # observer receives
    n = len(msgs)

    def numbers(field: str, dtype: type = float) -> np.ndarray:
        return np.fromiter(map(_FIELD[field], msgs), dtype, n)

    def vectors(field: str) -> np.ndarray:
        return np.fromiter(chain.from_iterable(map(_FIELD[field], msgs)), float, 3 * n).reshape(
            n, 3
        )

    diags = list(map(_FIELD["diagnostics"], msgs))
    diag = np.full((n, _ND), np.nan)
    law = np.full(n, NO_LAW, dtype=np.int8)
    given = [i for i, d in enumerate(diags) if d is not None]
    if given:
        ds = [diags[i] for i in given]
        diag[given] = np.fromiter(
            chain.from_iterable((*d[:6], *d[7:]) for d in ds), float, _ND * len(ds)
        ).reshape(-1, _ND)
        law[given] = [LAW_CODE[d[6]] for d in ds]
    misses = ages = send_hz = None
    if links is not None:
        runtimes = list(map(_FIELD["runtime"], msgs))
        misses = np.fromiter((-1 if r is None else r[0] for r in runtimes), np.int64, n)
        ages = _link_ages(msgs, runtimes, links)
        send_hz = np.fromiter((np.nan if r is None else r[2] for r in runtimes), float, n)
    return Columns(
        numbers("step", np.int64),
        numbers("vessel", np.int64),
        numbers("t"),
        vectors("pose"),
        vectors("nu"),
        diag,
        law,
        misses,
        ages,
        send_hz,
    )


_FIELD = {f: itemgetter(i) for i, f in enumerate(StateMessage._fields)}


class Links:
    """Links (follower, neighbour) by index, found in bulk: a message's link ages name the
    neighbour, the link is (the message's vessel, that neighbour)."""

    def __init__(self, links: Sequence[tuple[int, int]]) -> None:
        self.links = tuple(links)
        pairs = np.array(self.links, dtype=np.int64).reshape(-1, 2)
        self.span = int(pairs.max(initial=0)) + 1
        keys = pairs[:, 0] * self.span + pairs[:, 1]
        self.order = np.argsort(keys)
        self.keys = keys[self.order]

    def __len__(self) -> int:
        return len(self.links)

    def find(self, follower: np.ndarray, neighbour: np.ndarray) -> np.ndarray:
        """The index of each link, -1 for pairs that are no link."""
        inside = (follower < self.span) & (neighbour < self.span) & (neighbour >= 0)
        want = np.where(inside, follower * self.span + neighbour, -1)
        at = np.minimum(np.searchsorted(self.keys, want), max(len(self.keys) - 1, 0))
        if len(self.keys) == 0:
            return np.full(len(want), -1, dtype=np.int64)
        return np.where(inside & (self.keys[at] == want), self.order[at], -1)


def _link_ages(
    msgs: Sequence[StateMessage], runtimes: Sequence[RuntimeInfo | None], links: Links
) -> np.ndarray:
    """(n, L) the age each message gives for each link into its vessel, NaN where none."""
    ages = np.full((len(msgs), len(links)), np.nan)
    pairs = [() if r is None else r[1] for r in runtimes]
    counts = np.fromiter(map(len, pairs), np.int64, len(pairs))
    total = int(counts.sum())
    if total == 0:
        return ages
    flat = np.fromiter(chain.from_iterable(chain.from_iterable(pairs)), float, 2 * total)
    flat = flat.reshape(total, 2)
    row = np.repeat(np.arange(len(msgs)), counts)
    vessel = np.fromiter(map(_FIELD["vessel"], msgs), np.int64, len(msgs))[row]
    k = links.find(vessel, flat[:, 0].astype(np.int64))
    hit = k >= 0
    ages[row[hit], k[hit]] = flat[hit, 1]
    return ages


class RecordBuilder:
    """Collects messages (or columns), in any order, and turns what it holds into a record.

    A vessel's message of a step that is given twice is kept once (the last given); messages
    of vessels outside `vessels` are left out and counted in `ignored`. With `links`, the
    records carry the messages' runtime figures for those links.
    """

    def __init__(
        self, vessels: Iterable[int], links: Sequence[tuple[int, int]] | None = None
    ) -> None:
        self.vessels = tuple(sorted(vessels))
        self.links = None if links is None else tuple(links)
        self._link_index = None if links is None else Links(links)
        self._column = np.full(max(self.vessels) + 1, -1, dtype=np.int64)
        self._column[list(self.vessels)] = np.arange(len(self.vessels))
        self._messages: list[StateMessage] = []
        self._columns: list[Columns] = []
        self.ignored = 0

    def add(self, msgs: Iterable[StateMessage]) -> None:
        self._messages.extend(msgs)

    def add_columns(self, cols: Columns) -> None:
        self._columns.append(cols)

    def __len__(self) -> int:
        """Messages given since the last take()."""
        return len(self._messages) + sum(len(c.step) for c in self._columns)

    def take(self) -> RunRecord:
        """A record of everything given since the last take()."""
        parts = self._columns
        if self._messages:
            parts.append(message_columns(self._messages, self._link_index))
        self._messages, self._columns = [], []
        if not parts:
            return RunRecord.empty(self.vessels)
        return self._record(parts[0] if len(parts) == 1 else _concat(parts))

    def _record(self, c: Columns) -> RunRecord:
        known = (c.vessel >= 0) & (c.vessel < len(self._column))
        col = np.full(len(c.vessel), -1, dtype=np.int64)
        col[known] = self._column[c.vessel[known]]
        keep = np.nonzero(col >= 0)[0]
        self.ignored += len(col) - len(keep)
        if len(keep) == 0:
            return RunRecord.empty(self.vessels)
        nv = len(self.vessels)
        key = c.step[keep] * nv + col[keep]
        # the last given of each (step, vessel): a stable sort keeps the given order of equal
        # keys, so the last of each run of equal keys is the last given
        order = np.argsort(key, kind="stable")
        skey = key[order]
        last = np.ones(len(skey), dtype=bool)
        last[:-1] = skey[1:] != skey[:-1]
        src = keep[order[last]]
        steps, rows = np.unique(c.step[src], return_inverse=True)
        cols = col[src]
        shape = (len(steps), nv)
        present = np.zeros(shape, dtype=bool)
        present[rows, cols] = True
        t = np.full(shape, np.nan)
        t[rows, cols] = c.t[src]
        pose = np.full((*shape, 3), np.nan)
        pose[rows, cols] = c.pose[src]
        nu = np.full((*shape, 3), np.nan)
        nu[rows, cols] = c.nu[src]
        diag = np.full((*shape, _ND), np.nan)
        diag[rows, cols] = c.diagnostics[src]
        law = np.full(shape, NO_LAW, dtype=np.int8)
        law[rows, cols] = c.law[src]
        runtime = None
        if self.links is not None:
            misses = np.full(shape, -1, dtype=np.int64)
            ages = np.full((len(steps), len(self.links)), np.nan)
            send_hz = np.full(shape, np.nan)
            if c.deadline_misses is not None and c.link_age_s is not None:
                misses[rows, cols] = c.deadline_misses[src]
                # a link's age is the follower's figure: at most one message per row gives it
                given = ~np.isnan(c.link_age_s[src])
                r, k = np.nonzero(given)
                ages[rows[r], k] = c.link_age_s[src][r, k]
            if c.send_hz is not None:
                send_hz[rows, cols] = c.send_hz[src]
            runtime = Runtime(self.links, misses, ages, send_hz)
        return RunRecord(Track(self.vessels, steps, present, t, pose), nu, diag, law, runtime)


def _concat(parts: Sequence[Columns]) -> Columns:
    def cat(name: str) -> np.ndarray | None:
        arrays = [getattr(p, name) for p in parts]
        return None if any(a is None for a in arrays) else np.concatenate(arrays)

    return Columns(*(cat(f) for f in Columns.__dataclass_fields__))  # type: ignore[arg-type]


# messages held at once while a run is turned into records: some 10 MB of message objects
BLOCK_MESSAGES = 10_000


def record_blocks(
    steps: Iterable[Mapping[int, StateMessage]],
    vessels: Iterable[int],
    block_messages: int = BLOCK_MESSAGES,
) -> Iterator[RunRecord]:
    """Records of consecutive whole steps, about `block_messages` messages each, from a run's
    messages step by step (simulation.simulate_steps): the run's messages are never all held."""
    builder = RecordBuilder(vessels)
    block_steps = max(1, block_messages // len(builder.vessels))
    n = 0
    for sent in steps:
        builder.add(sent.values())
        n += 1
        if n == block_steps:
            yield builder.take()
            n = 0
    if n:
        yield builder.take()


def record_of(rows: Iterable[StateMessage], vessels: Iterable[int] | None = None) -> RunRecord:
    """A record of `rows` (of `vessels`, default every vessel they come from)."""
    rows = list(rows)
    builder = RecordBuilder(vessels if vessels is not None else {m.vessel for m in rows} or {0})
    builder.add(rows)
    return builder.take()


def merge_tracks(tracks: Sequence[Track]) -> Track:
    """One track of every step of `tracks` (same vessels); where two give the same vessel's
    step, the later one wins."""
    if len(tracks) == 1:
        return tracks[0]
    steps, placed = _union([tr.steps for tr in tracks])
    shape = (len(steps), len(tracks[0].vessels))
    present = np.zeros(shape, dtype=bool)
    t = np.full(shape, np.nan)
    pose = np.full((*shape, 3), np.nan)
    for tr, rows in zip(tracks, placed, strict=True):
        r, c = np.nonzero(tr.present)
        present[rows[r], c] = True
        t[rows[r], c] = tr.t[r, c]
        pose[rows[r], c] = tr.pose[r, c]
    return Track(tracks[0].vessels, steps, present, t, pose)


def merge(records: Sequence[RunRecord]) -> RunRecord:
    """One record of every step of `records` (same vessels); where two give the same
    vessel's step, the later one wins. Runtime figures are left out: they are only logged live."""
    if len(records) == 1:
        return records[0]
    track = merge_tracks([r.track for r in records])
    placed = _union([r.steps for r in records])[1]
    shape = track.present.shape
    nu = np.full((*shape, 3), np.nan)
    diag = np.full((*shape, _ND), np.nan)
    law = np.full(shape, NO_LAW, dtype=np.int8)
    for rec, rows in zip(records, placed, strict=True):
        r, c = np.nonzero(rec.present)
        nu[rows[r], c] = rec.nu[r, c]
        diag[rows[r], c] = rec.diagnostics[r, c]
        law[rows[r], c] = rec.law[r, c]
    return RunRecord(track, nu, diag, law)


def _union(step_sets: Sequence[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    steps = np.unique(np.concatenate(step_sets))
    return steps, [np.searchsorted(steps, s) for s in step_sets]


def messages(record: RunRecord) -> list[StateMessage]:
    """The record's messages in (step, vessel) order; what a record does not hold (send wall
    time, derivatives, runtime figures) is zero or None."""
    tr = record.track
    r, c = np.nonzero(tr.present)
    vessels = np.array(tr.vessels)[c].tolist()
    steps = tr.steps[r].tolist()
    t = tr.t[r, c].tolist()
    pose = tr.pose[r, c].tolist()
    nu = record.nu[r, c].tolist()
    diag = record.diagnostics[r, c].tolist()
    law = record.law[r, c].tolist()
    zero = (0.0, 0.0, 0.0)

    def diagnostics(i: int) -> Diagnostics | None:
        if law[i] == NO_LAW:
            return None
        d = diag[i]  # Diagnostics' fields less its law, which comes seventh
        return Diagnostics._make([*d[:6], LAWS[law[i]], *d[6:]])

    return [
        StateMessage(
            vessels[i],
            steps[i],
            t[i],
            0.0,
            tuple(pose[i]),
            tuple(nu[i]),
            zero,
            zero,
            zero,
            diagnostics(i),
        )
        for i in range(len(r))
    ]
