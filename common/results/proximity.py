"""Closest approach: how near the vessels of a fleet came to each other.

For every pair of vessels a < b of a track it measures the minimum over the run of
the centre-to-centre distance |(x_a, y_a) - (x_b, y_b)| in the inertial frame, over the steps
at which both vessels are in the track (`present`) with a finite position, and the first step
at which that minimum happened. The clearance is that distance less two hull radii (the hulls
as circles: a negative clearance is an overlap); a pair is a violation when its distance is
below the safety distance.

Computed on a run's Track (common.results.record), a block of steps at a time (ApproachTracker.add;
`closest_approach` for a whole track), so memory is bounded by BLOCK_ELEMENTS whatever the
run's length, and the result does not depend on how the steps are cut into blocks or in what
order they come (ties go to the earliest step). Two ways, the same numbers:

- every pair, by brute force over blocks of steps: O(steps x pairs), vectorized. Used when the
  fleet has at most BRUTE_FORCE_PAIRS pairs (about 180 vessels), or when every pair is asked
  for (`keep=None`).
- pruned, for larger fleets: a k-d tree (scipy.spatial.cKDTree) of the vessels gives only
  the pairs within r = max(safety distance, the `keep`-th smallest minimum found so far); r
  never grows. A pair among the `keep` closest of the run, or closer than the safety
  distance, is within r at the step of its minimum, so those pairs are exact; the others are
  not needed. One tree per block of COHERENT_ROWS steps, of the block's first step, searched
  within r plus twice the farthest any vessel moves in the block (per step where some
  vessel is missing). The result holds the `keep` closest pairs (`every_pair` False) and
  the exact count of violations.

Pure: numpy, and scipy for the pruned computation only (imported there), no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from flotilla.common.results.record import Track

# float64 elements per temporary array of a brute-force block: a block of steps is cut so that
# steps x pairs stays below this (2 MB per array, two at a time; measured at 100 vessels,
# 1.5 times as fast as 8 MB blocks, and blocks of a few steps cost more per step)
BLOCK_ELEMENTS = 1 << 18
# above this many pairs (and unless every pair is asked for) the pruned computation is used
BRUTE_FORCE_PAIRS = 1 << 14
# fleet_minimum: rows (steps) per block bounded together; the longer a block, the farther the
# vessels move within it and the more pairs must be measured
COHERENT_ROWS = 32


@dataclass(frozen=True, slots=True)
class Approach:
    """One pair's closest approach: vessel ids a < b, the distance, the clearance (distance
    less two hull radii), and the first step (and its time) at which it happened."""

    a: int
    b: int
    distance_m: float
    clearance_m: float
    step: int
    t_s: float

    @property
    def name(self) -> str:
        return f"{self.a}-{self.b}"


@dataclass(frozen=True, slots=True)
class ClosestApproach:
    """The closest approach of a fleet's pairs.

    `pairs`: closest first (ties: earliest, then by vessel ids). With `every_pair`, every pair
    of vessels that was ever in the track together; otherwise the `keep` closest (so every
    violation, if there are at most `keep`). `violation_count` counts the pairs closer than
    `safety_distance_m`, exactly, in both cases.
    """

    vessels: tuple[int, ...]
    hull_radius_m: float
    safety_distance_m: float
    pairs: tuple[Approach, ...]
    every_pair: bool
    violation_count: int

    @property
    def closest(self) -> Approach | None:
        return self.pairs[0] if self.pairs else None

    @property
    def violations(self) -> tuple[Approach, ...]:
        """The pairs in `pairs` closer than the safety distance, closest first."""
        return tuple(p for p in self.pairs if p.distance_m < self.safety_distance_m)

    @property
    def pair_count(self) -> int:
        """Pairs of vessels in the fleet."""
        n = len(self.vessels)
        return n * (n - 1) // 2


class ApproachTracker:
    """Closest approach of `vessels`, fed with tracks of any steps (ApproachTracker.add).

    `keep`: None for every pair (brute force, whatever the size); otherwise at least the
    `keep` closest pairs and every violation are exact, and a fleet of more than
    `brute_force_pairs` pairs is pruned (module docstring). A step is paired within one
    added track: a step split over two tracks is not paired across them (give whole steps).
    """

    def __init__(
        self,
        vessels: Sequence[int],
        hull_radius_m: float,
        safety_distance_m: float,
        keep: int | None = None,
        brute_force_pairs: int = BRUTE_FORCE_PAIRS,
    ) -> None:
        if keep is not None and keep < 1:
            raise ValueError(f"keep {keep}: must be at least 1")
        self.vessels = tuple(vessels)
        self.hull_radius_m = hull_radius_m
        self.safety_distance_m = safety_distance_m
        self.keep = keep
        nv = len(self.vessels)
        self.pruned = keep is not None and nv * (nv - 1) // 2 > brute_force_pairs
        if self.pruned:
            # the pairs found so far, by key a * nv + b (columns a < b), sorted
            self._key = np.zeros(0, dtype=np.int64)
            ia = ib = np.zeros(0, dtype=np.int64)
        else:
            ia, ib = _pairs_of(nv)
            self._key = ia.astype(np.int64) * nv + ib
        self._ia, self._ib = ia.astype(np.int64), ib.astype(np.int64)
        self._d2 = np.full(len(self._key), np.inf)  # squared distance of the minimum
        self._step = np.full(len(self._key), -1, dtype=np.int64)
        self._t = np.full(len(self._key), np.nan)

    def add(self, track: Track) -> None:
        if track.vessels != self.vessels:
            raise ValueError(f"track of vessels {track.vessels}, expected {self.vessels}")
        if len(track.steps) == 0 or len(self.vessels) < 2:
            return
        xy = track.pose[:, :, :2]
        valid = track.present & np.isfinite(xy).all(axis=2)
        if self.pruned:
            self._add_pruned(track, xy, valid)
        else:
            self._add_brute(track, xy, valid)

    # --- every pair -----------------------------------------------------------------------

    def _add_brute(self, track: Track, xy: np.ndarray, valid: np.ndarray) -> None:
        ia, ib = self._ia, self._ib
        cols = np.arange(len(ia))
        rows = max(1, BLOCK_ELEMENTS // len(ia))
        for lo in range(0, len(track.steps), rows):
            sl = slice(lo, lo + rows)
            d2 = _pair_d2(*_coordinates(xy[sl], valid[sl]), ia, ib)
            r = d2.argmin(axis=0)  # the first of equal minima: the earliest row
            best = d2[r, cols]
            steps = track.steps[sl][r]
            self._merge_dense(best, steps, track.t[sl][r, ia])

    def _merge_dense(self, d2: np.ndarray, steps: np.ndarray, t: np.ndarray) -> None:
        better = np.isfinite(d2) & (
            (d2 < self._d2) | ((d2 == self._d2) & (steps < self._step))
        )
        self._d2[better] = d2[better]
        self._step[better] = steps[better]
        self._t[better] = t[better]

    # --- pruned ---------------------------------------------------------------------------

    def _add_pruned(self, track: Track, xy: np.ndarray, valid: np.ndarray) -> None:
        for lo in range(0, len(track.steps), COHERENT_ROWS):
            sl = slice(lo, lo + COHERENT_ROWS)
            if valid[sl].all() and np.isfinite(_kth_smallest(self._d2, self.keep or 1)):
                self._add_pruned_block(track, xy, sl)
            else:
                for r in range(*sl.indices(len(track.steps))):
                    self._add_pruned_row(track, xy, valid, r)

    def _add_pruned_block(self, track: Track, xy: np.ndarray, sl: slice) -> None:
        """Rows whose vessels are all valid, at once: a pair within the pruning radius r at
        some row is within r + disp_a + disp_b at the first (disp: how far a vessel moves
        from its first position in the block), so one k-d tree of the first row gives every
        pair to measure."""
        from scipy.spatial import cKDTree  # here only: its import costs some 0.2 s

        assert self.keep is not None
        nv = len(self.vessels)
        radius2 = max(self.safety_distance_m**2, _kth_smallest(self._d2, self.keep))
        x, y = _coordinates(xy[sl], np.ones(xy[sl].shape[:2], dtype=bool))
        disp = np.hypot(x - x[0], y - y[0]).max(axis=0)
        reach = float(np.sqrt(radius2)) + 2.0 * float(disp.max())
        found = cKDTree(xy[sl][0]).query_pairs(reach * (1 + 1e-9) + 1e-9, output_type="ndarray")
        if len(found) == 0:
            return
        a, b = np.minimum(found[:, 0], found[:, 1]), np.maximum(found[:, 0], found[:, 1])
        d2 = _pair_d2(x, y, a, b)
        r = d2.argmin(axis=0)  # the first of equal minima: the earliest row
        best = d2[r, np.arange(len(a))]
        within = best <= radius2
        a, b, r, best = a[within], b[within], r[within], best[within]
        if len(a):
            self._merge_sparse(a * nv + b, best, track.steps[sl][r], track.t[sl][r, a])

    def _add_pruned_row(self, track: Track, xy: np.ndarray, valid: np.ndarray, r: int) -> None:
        from scipy.spatial import cKDTree  # here only: its import costs some 0.2 s

        assert self.keep is not None
        nv = len(self.vessels)
        cols = np.flatnonzero(valid[r])
        if len(cols) < 2:
            return
        pts = xy[r, cols]
        tree = cKDTree(pts)
        radius2 = max(self.safety_distance_m**2, _kth_smallest(self._d2, self.keep))
        if np.isfinite(radius2):
            found = tree.query_pairs(np.sqrt(radius2), output_type="ndarray")
        else:
            # fewer than `keep` pairs known: each vessel with its `keep` nearest holds the
            # step's `keep` closest pairs; with those within the safety distance
            k = min(self.keep + 1, len(cols))
            _, near = tree.query(pts, k=k)
            near = np.asarray(near).reshape(len(cols), k)
            i = np.repeat(np.arange(len(cols)), k - 1)
            j = near[:, 1:].ravel()
            found = np.concatenate(
                [
                    np.stack([i, j], axis=1),
                    tree.query_pairs(self.safety_distance_m, output_type="ndarray"),
                ]
            )
        if len(found) == 0:
            return
        a = cols[np.minimum(found[:, 0], found[:, 1])]
        b = cols[np.maximum(found[:, 0], found[:, 1])]
        keep = a != b  # a point found as its own neighbour (coincident points)
        a, b = a[keep], b[keep]
        d2 = _pair_d2(*_coordinates(xy[r : r + 1], valid[r : r + 1]), a, b)[0]
        within = d2 <= radius2
        a, b, d2 = a[within], b[within], d2[within]
        if len(a):
            step = np.full(len(a), track.steps[r], dtype=np.int64)
            self._merge_sparse(a * nv + b, d2, step, track.t[r, a])

    def _merge_sparse(
        self, key: np.ndarray, d2: np.ndarray, step: np.ndarray, t: np.ndarray
    ) -> None:
        """Fold pairs (any order, repeats allowed) into the known pairs, then drop the pairs
        that can no longer matter (farther than the pruning radius)."""
        key = np.concatenate([self._key, key])
        d2 = np.concatenate([self._d2, d2])
        step = np.concatenate([self._step, step])
        t = np.concatenate([self._t, t])
        # per key the smallest d2, then the earliest step
        order = np.lexsort((step, d2, key))
        key, d2, step, t = key[order], d2[order], step[order], t[order]
        first = np.ones(len(key), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        key, d2, step, t = key[first], d2[first], step[first], t[first]
        assert self.keep is not None
        radius2 = max(self.safety_distance_m**2, _kth_smallest(d2, self.keep))
        near = d2 <= radius2
        nv = len(self.vessels)
        self._key, self._d2, self._step, self._t = key[near], d2[near], step[near], t[near]
        self._ia, self._ib = self._key // nv, self._key % nv

    # --- result ---------------------------------------------------------------------------

    def result(self) -> ClosestApproach:
        seen = np.flatnonzero(np.isfinite(self._d2))
        d = np.sqrt(self._d2[seen])
        ia, ib, step, t = self._ia[seen], self._ib[seen], self._step[seen], self._t[seen]
        ids = np.array(self.vessels, dtype=np.int64)
        a, b = ids[ia], ids[ib]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        order = np.lexsort((hi, lo, step, d))
        violation_count = int((d < self.safety_distance_m).sum())
        if self.keep is not None:
            order = order[: self.keep]
        r2 = 2.0 * self.hull_radius_m
        pairs = tuple(
            Approach(int(lo[i]), int(hi[i]), float(d[i]), float(d[i]) - r2, int(step[i]),
                     float(t[i]))
            for i in order.tolist()
        )
        return ClosestApproach(
            self.vessels,
            self.hull_radius_m,
            self.safety_distance_m,
            pairs,
            self.keep is None,
            violation_count,
        )


def _coordinates(xy: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y (S, V), contiguous, NaN where not valid."""
    x, y = np.array(xy[:, :, 0]), np.array(xy[:, :, 1])
    if not valid.all():
        x[~valid] = np.nan
        y[~valid] = np.nan
    return x, y


def _pair_d2(x: np.ndarray, y: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S, P) squared distances of pairs (columns a, b) at each row, from _coordinates; inf
    where either is not valid. The one formula of every computation here, so that they agree
    to the bit."""
    # np.take and in place: half the time of fancy indexing and new arrays
    dx = np.take(x, a, axis=1)
    dx -= np.take(x, b, axis=1)
    dy = np.take(y, a, axis=1)
    dy -= np.take(y, b, axis=1)
    with np.errstate(over="ignore"):
        dx *= dx
        dy *= dy
    dx += dy
    np.copyto(dx, np.inf, where=np.isnan(dx))
    return dx


@lru_cache(maxsize=8)
def _pairs_of(nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Columns (a, b), a < b, of every pair of nv vessels, in order of a then b (read only:
    shared between calls, the observer's every 0.1 s)."""
    ia, ib = np.triu_indices(nv, 1)
    ia.flags.writeable = False
    ib.flags.writeable = False
    return ia, ib


def _kth_smallest(d2: np.ndarray, k: int) -> float:
    """The k-th smallest of d2 (inf where fewer than k are finite)."""
    if len(d2) < k:
        return float("inf")
    return float(np.partition(d2, k - 1)[k - 1])


def closest_approach(
    track: Track, hull_radius_m: float, safety_distance_m: float, keep: int | None = None
) -> ClosestApproach:
    """The closest approach of the pairs of a whole track (see ApproachTracker)."""
    tracker = ApproachTracker(track.vessels, hull_radius_m, safety_distance_m, keep)
    tracker.add(track)
    return tracker.result()


def fleet_minimum(
    xy: np.ndarray, valid: np.ndarray, brute_force_pairs: int = BRUTE_FORCE_PAIRS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row (a step): the smallest distance between two valid vessels and the columns of
    that pair, a < b (of equal ones the first by a, then b); (inf, -1, -1) for a row with
    fewer than two. xy (S, V, 2), valid (S, V).

    Rows come in blocks. A block whose vessels are all valid is done at once: the closest
    pair of its first row, over the whole block, bounds every row's minimum u from above; a
    vessel moves at most disp_v from its first position within the block, so a pair can be
    any row's closest only if d_ab(first row) - disp_a - disp_b <= u. Those pairs alone
    are measured at every row: the same numbers as every pair, a fraction of the work.
    Other rows are done one by one: every pair, or above `brute_force_pairs` a k-d tree.
    """
    n, nv = valid.shape
    dist = np.full(n, np.inf)
    ca = np.full(n, -1, dtype=np.int64)
    cb = np.full(n, -1, dtype=np.int64)
    valid = valid & np.isfinite(xy).all(axis=2)
    if nv < 2 or n == 0:
        return dist, ca, cb
    kd = nv * (nv - 1) // 2 > brute_force_pairs
    for lo in range(0, n, COHERENT_ROWS):
        sl = slice(lo, lo + COHERENT_ROWS)
        if valid[sl].all():
            d2, a, b = _block_minimum(xy[sl], kd)
        else:
            d2, a, b = _rows_minimum(xy[sl], valid[sl], kd)
        dist[sl], ca[sl], cb[sl] = np.sqrt(d2), a, b
    return dist, ca, cb


def _block_minimum(xy: np.ndarray, kd: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fleet_minimum of rows whose vessels are all valid (its docstring): squared distance
    and columns per row."""
    nv = xy.shape[1]
    x, y = _coordinates(xy, np.ones(xy.shape[:2], dtype=bool))
    if kd:
        from scipy.spatial import cKDTree  # here only: its import costs some 0.2 s

        tree = cKDTree(xy[0])
        d, j = tree.query(xy[0], k=2)
        other = np.where(j[:, 1] == np.arange(nv), j[:, 0], j[:, 1])
        i = int(np.argmin(d[:, 1]))
        a0, b0 = np.array([i]), np.array([other[i]])
    else:
        ia, ib = _pairs_of(nv)
        first = _pair_d2(x[:1], y[:1], ia, ib)[0]
        p = int(np.argmin(first))
        a0, b0 = ia[p : p + 1], ib[p : p + 1]
    bound = float(np.sqrt(_pair_d2(x, y, a0, b0).max()))
    disp = np.hypot(x - x[0], y - y[0]).max(axis=0)
    # a little slack: the bound is a sum of rounded numbers
    slack = 1e-9 * (1.0 + bound + float(disp.max()))
    if kd:
        found = tree.query_pairs(bound + 2.0 * float(disp.max()) + slack, output_type="ndarray")
        ia, ib = np.minimum(found[:, 0], found[:, 1]), np.maximum(found[:, 0], found[:, 1])
        first = _pair_d2(x[:1], y[:1], ia, ib)[0]
    near = np.sqrt(first) - disp[ia] - disp[ib] <= bound + slack
    ia, ib = ia[near], ib[near]
    order = np.lexsort((ib, ia))  # the tie-break: first by a, then b
    ia, ib = ia[order], ib[order]
    d2 = _pair_d2(x, y, ia, ib)
    p = d2.argmin(axis=1)
    return d2[np.arange(len(p)), p], ia[p], ib[p]


def _rows_minimum(
    xy: np.ndarray, valid: np.ndarray, kd: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fleet_minimum of rows one by one (some vessels not valid): squared distance and
    columns per row, (inf, -1, -1) for a row with fewer than two."""
    n, nv = valid.shape
    d2 = np.full(n, np.inf)
    ca = np.full(n, -1, dtype=np.int64)
    cb = np.full(n, -1, dtype=np.int64)
    if not kd:
        ia, ib = _pairs_of(nv)
        rows = max(1, BLOCK_ELEMENTS // len(ia))
        for lo in range(0, n, rows):
            sl = slice(lo, lo + rows)
            all_d2 = _pair_d2(*_coordinates(xy[sl], valid[sl]), ia, ib)
            p = all_d2.argmin(axis=1)
            d2[sl] = all_d2[np.arange(len(p)), p]
            ca[sl], cb[sl] = ia[p], ib[p]
        none = ~np.isfinite(d2)
        ca[none], cb[none] = -1, -1
        return d2, ca, cb
    from scipy.spatial import cKDTree  # here only: its import costs some 0.2 s

    for k in range(n):
        cols = np.flatnonzero(valid[k])
        if len(cols) < 2:
            continue
        pts = xy[k, cols]
        d, j = cKDTree(pts).query(pts, k=2)
        # with coincident points a point may be given as its own second neighbour
        other = np.where(j[:, 1] == np.arange(len(cols)), j[:, 0], j[:, 1])
        i = int(np.argmin(d[:, 1]))
        a, b = sorted((int(cols[i]), int(cols[other[i]])))
        dx, dy = xy[k, a] - xy[k, b]
        d2[k], ca[k], cb[k] = dx * dx + dy * dy, a, b
    return d2, ca, cb


def pairs_within(
    xy: np.ndarray, valid: np.ndarray, radius: float, brute_force_pairs: int = BRUTE_FORCE_PAIRS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pair of valid vessels within `radius` of each other at each row (a step): their
    rows and columns a < b, by row then a then b. xy (S, V, 2), valid (S, V). Every pair at
    once over blocks of rows, or above `brute_force_pairs` a k-d tree per row."""
    n, nv = valid.shape
    valid = valid & np.isfinite(xy).all(axis=2)
    none = np.zeros(0, dtype=np.int64)
    if nv < 2 or n == 0:
        return none, none, none
    r2 = radius * radius
    out_r, out_a, out_b = [none], [none], [none]
    if nv * (nv - 1) // 2 <= brute_force_pairs:
        ia, ib = _pairs_of(nv)
        rows = max(1, BLOCK_ELEMENTS // len(ia))
        for lo in range(0, n, rows):
            sl = slice(lo, lo + rows)
            r, p = np.nonzero(_pair_d2(*_coordinates(xy[sl], valid[sl]), ia, ib) <= r2)
            out_r.append(r + lo)
            out_a.append(ia[p])
            out_b.append(ib[p])
        return _joined(out_r), _joined(out_a), _joined(out_b)
    from scipy.spatial import cKDTree  # here only: its import costs some 0.2 s

    for k in range(n):
        cols = np.flatnonzero(valid[k])
        if len(cols) < 2:
            continue
        found = cKDTree(xy[k, cols]).query_pairs(radius, output_type="ndarray")
        a, b = cols[found.min(axis=1)], cols[found.max(axis=1)]
        order = np.lexsort((b, a))
        out_r.append(np.full(len(a), k, dtype=np.int64))
        out_a.append(a[order])
        out_b.append(b[order])
    return _joined(out_r), _joined(out_a), _joined(out_b)


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts).astype(np.int64, copy=False)
