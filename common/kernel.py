"""The one kernel every engine runs: the functions marked @kernel.

A kernel function is plain Python over floats, tuples and NamedTuples, written in the subset
that numba compiles (no None, no dataclasses, no f-strings, no dicts). Interpreted, it is the
vessel process's step and the reference's; compiled by common.simulation.compiled, the same
source is the batch engine's and `simulate`'s. Marking a function costs nothing here: this
module imports no compiler, so a vessel process never loads one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable[..., object])

KERNEL: list[Callable[..., object]] = []  # in the order they were marked


def kernel(f: F) -> F:
    """Mark `f` as part of the kernel (common.simulation.compiled compiles every one); `f`
    itself is returned unchanged."""
    KERNEL.append(f)
    return f
