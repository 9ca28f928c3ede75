"""A set of step numbers kept as ranges: which steps a vessel sent, which of them a receiver
heard (pure). A link that carries every step is one range however long the run; one that
loses or skips steps is a range per run of steps between them."""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Iterator


class StepSet:
    """Steps as sorted, disjoint, non-adjacent inclusive ranges [first, last]."""

    def __init__(self, ranges: Iterable[Iterable[int]] = ()) -> None:
        self._first: list[int] = []
        self._last: list[int] = []
        self._n = 0
        for r in ranges:
            a, b = r
            self.add_range(int(a), int(b))

    def __len__(self) -> int:
        return self._n

    def __contains__(self, step: int) -> bool:
        i = bisect.bisect_right(self._first, step) - 1
        return i >= 0 and step <= self._last[i]

    def add(self, step: int) -> None:
        first, last = self._first, self._last
        if last and step == last[-1] + 1:  # the common case: the next step
            last[-1] = step
            self._n += 1
            return
        i = bisect.bisect_right(first, step) - 1
        if i >= 0 and step <= last[i]:
            return
        joins_left = i >= 0 and last[i] == step - 1
        joins_right = i + 1 < len(first) and first[i + 1] == step + 1
        if joins_left and joins_right:
            last[i] = last[i + 1]
            del first[i + 1], last[i + 1]
        elif joins_left:
            last[i] = step
        elif joins_right:
            first[i + 1] = step
        else:
            first.insert(i + 1, step)
            last.insert(i + 1, step)
        self._n += 1

    def add_range(self, a: int, b: int) -> None:
        """Steps a to b inclusive (none if b < a), merged with the ranges they meet or touch:
        a range's cost, not its length's."""
        if b < a:
            return
        first, last = self._first, self._last
        i = bisect.bisect_left(last, a - 1)  # the first range that ends where [a, b] may join
        j = bisect.bisect_right(first, b + 1)  # ... and the ranges before j start within reach
        removed = 0
        if i < j:
            a, b = min(a, first[i]), max(b, last[j - 1])
            removed = sum(last[k] - first[k] + 1 for k in range(i, j))
            del first[i:j], last[i:j]
        first.insert(i, a)
        last.insert(i, b)
        self._n += b - a + 1 - removed

    def ranges(self) -> list[list[int]]:
        return [[a, b] for a, b in zip(self._first, self._last, strict=True)]

    def __iter__(self) -> Iterator[int]:
        for a, b in zip(self._first, self._last, strict=True):
            yield from range(a, b + 1)

    def minus(self, other: StepSet) -> StepSet:
        """The steps of this set that are not in `other`, range by range."""
        out = StepSet()
        of, ol = other._first, other._last
        for a, b in zip(self._first, self._last, strict=True):
            k = a  # the first step of [a, b] not yet placed
            i = bisect.bisect_left(ol, a)  # other's first range that ends at a or later
            while i < len(of) and of[i] <= b:
                out.add_range(k, of[i] - 1)
                k = max(k, ol[i] + 1)
                i += 1
            out.add_range(k, b)
        return out
