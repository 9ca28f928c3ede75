"""The safety filter's quadratic program, exactly: two unknowns, linear constraints.

    minimise  w1 (u1 - n1)^2 + w2 (u2 - n2)^2   subject to  a_k . u <= b_k,  k = 1 .. m

Scaled to z = (sqrt(w1) u1, sqrt(w2) u2) it is the Euclidean projection of the nominal point
onto a convex polygon. Its minimiser is the nominal point itself, or the projection onto one
constraint's line, or a vertex where two lines meet (the KKT conditions in the plane: at most
two constraints are needed to hold it). solve() tries every such candidate and keeps the
feasible one nearest the nominal: exact, and small enough (m is a handful) to be cheaper than
a general solver's set-up. Where no candidate is feasible, neither is the program.

Part of the kernel (common.kernel): plain floats and lists, interpreted or compiled alike.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flotilla.common.kernel import kernel

Row = tuple[float, float, float]  # a1, a2, b: a . u <= b
TOLERANCE = 1e-9  # of a constraint's slack, relative to its row's scale


class Solution(NamedTuple):
    u1: float
    u2: float
    feasible: bool


@kernel
def satisfies(rows: list[Row], u1: float, u2: float) -> bool:
    for a1, a2, b in rows:
        if a1 * u1 + a2 * u2 - b > TOLERANCE * (1.0 + abs(b) + abs(a1) + abs(a2)):
            return False
    return True


@kernel
def solve(n1: float, n2: float, w1: float, w2: float, rows: list[Row]) -> Solution:
    """The minimiser of the program above, or the nominal with feasible = False."""
    if satisfies(rows, n1, n2):
        return Solution(n1, n2, True)
    s1, s2 = math.sqrt(w1), math.sqrt(w2)
    best, b1, b2 = math.inf, n1, n2
    m = len(rows)
    for i in range(m):  # on one constraint's line: the projection there
        a1, a2, b = rows[i]
        c1, c2 = a1 / s1, a2 / s2  # the row in z
        cc = c1 * c1 + c2 * c2
        if cc == 0.0:
            continue
        excess = (a1 * n1 + a2 * n2 - b) / cc
        u1, u2 = n1 - excess * c1 / s1, n2 - excess * c2 / s2
        d = w1 * (u1 - n1) * (u1 - n1) + w2 * (u2 - n2) * (u2 - n2)
        if d < best and satisfies(rows, u1, u2):
            best, b1, b2 = d, u1, u2
    for i in range(m):  # where two lines meet
        a1, a2, b = rows[i]
        for j in range(i + 1, m):
            e1, e2, f = rows[j]
            det = a1 * e2 - a2 * e1
            if abs(det) <= 1e-12 * (abs(a1 * e2) + abs(a2 * e1)) or det == 0.0:
                continue
            u1, u2 = (b * e2 - a2 * f) / det, (a1 * f - b * e1) / det
            d = w1 * (u1 - n1) * (u1 - n1) + w2 * (u2 - n2) * (u2 - n2)
            if d < best and satisfies(rows, u1, u2):
                best, b1, b2 = d, u1, u2
    return Solution(b1, b2, best < math.inf)
