"""A set of step numbers kept as ranges: which steps a vessel sent, which of them a receiver
heard (pure). A run of 20 000 steps with a few hundred losses is a few hundred ranges, not
20 000 numbers, in a vessel's stats."""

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
            for k in range(int(a), int(b) + 1):
                self.add(k)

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

    def ranges(self) -> list[list[int]]:
        return [[a, b] for a, b in zip(self._first, self._last, strict=True)]

    def __iter__(self) -> Iterator[int]:
        for a, b in zip(self._first, self._last, strict=True):
            yield from range(a, b + 1)

    def minus(self, other: StepSet) -> StepSet:
        """The steps of this set that are not in `other`."""
        out = StepSet()
        for k in self:
            if k not in other:
                out.add(k)
        return out
