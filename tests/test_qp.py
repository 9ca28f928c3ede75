"""The safety filter's program (common.safety.qp) against scipy's general solvers: the same
minimiser where it is feasible, and infeasible exactly where a linear program finds no point."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

from flotilla.common.safety.qp import Row, satisfies, solve


def random_program(rng: random.Random) -> tuple[float, float, float, float, list[Row]]:
    n1, n2 = rng.uniform(-5, 5), rng.uniform(-2, 2)
    w1, w2 = rng.uniform(0.05, 4.0), rng.uniform(0.05, 4.0)
    rows: list[Row] = [(1.0, 0.0, 5.0), (-1.0, 0.0, 5.0), (0.0, 1.0, 2.0), (0.0, -1.0, 2.0)]
    for _ in range(rng.randint(1, 5)):
        a = rng.uniform(0, 2 * math.pi)
        scale = rng.uniform(0.1, 10.0)
        rows.append((scale * math.cos(a), scale * math.sin(a), scale * rng.uniform(-4.0, 3.0)))
    return n1, n2, w1, w2, rows


def scipy_program(n1: float, n2: float, w1: float, w2: float, rows: list[Row]):
    """The same program another way: feasibility by scipy's linear program, then the
    minimiser from its dual, a bound-constrained smooth problem for L-BFGS-B. In the scaled
    z = W^(1/2) u the program projects z_n onto G z <= g; its dual is
    min over lambda >= 0 of |G^T lambda|^2 / 2 - lambda . (G z_n - g), and z = z_n - G^T lambda."""
    a = np.array([r[:2] for r in rows])
    b = np.array([r[2] for r in rows])
    if linprog(np.zeros(2), A_ub=a, b_ub=b, bounds=[(None, None)] * 2).status != 0:
        return None
    scale = np.sqrt([w1, w2])
    g = a / scale  # the rows in z
    zn = np.array([n1, n2]) * scale
    c = g @ zn - b

    def dual(lam: np.ndarray) -> tuple[float, np.ndarray]:
        v = g.T @ lam
        return 0.5 * v @ v - lam @ c, g @ v - c

    res = minimize(dual, np.zeros(len(rows)), jac=True, method="L-BFGS-B",
                   bounds=[(0.0, None)] * len(rows),
                   options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000})
    return (zn - g.T @ res.x) / scale


@pytest.mark.parametrize("seed", range(150))
def test_the_exact_program_agrees_with_scipy(seed: int) -> None:
    rng = random.Random(seed)
    n1, n2, w1, w2, rows = random_program(rng)
    sol = solve(n1, n2, w1, w2, rows)
    ref = scipy_program(n1, n2, w1, w2, rows)
    assert sol.feasible == (ref is not None)
    if ref is None:
        return
    assert satisfies(rows, sol.u1, sol.u2)
    cost = w1 * (sol.u1 - n1) ** 2 + w2 * (sol.u2 - n2) ** 2
    ref_cost = w1 * (ref[0] - n1) ** 2 + w2 * (ref[1] - n2) ** 2
    assert cost <= ref_cost + 1e-7 * (1.0 + ref_cost)
    assert math.hypot(sol.u1 - ref[0], sol.u2 - ref[1]) < 1e-4 * (1 + math.hypot(*ref))


def test_both_outcomes_are_drawn() -> None:
    """The random programs above include feasible ones with the nominal cut off, and
    infeasible ones."""
    outcomes = set()
    for seed in range(150):
        n1, n2, w1, w2, rows = random_program(random.Random(seed))
        sol = solve(n1, n2, w1, w2, rows)
        outcomes.add("infeasible" if not sol.feasible else
                     "nominal" if (sol.u1, sol.u2) == (n1, n2) else "moved")
    assert outcomes == {"infeasible", "nominal", "moved"}


def test_a_feasible_nominal_is_returned_as_it_is() -> None:
    sol = solve(0.3, -0.2, 1.0, 1.0, [(1.0, 0.0, 1.0), (0.0, 1.0, 1.0)])
    assert (sol.u1, sol.u2, sol.feasible) == (0.3, -0.2, True)


def test_the_projection_is_weighted() -> None:
    """One constraint u1 + u2 <= 0 from (1, 1): a heavier weight on u1 moves u2 instead."""
    sol = solve(1.0, 1.0, 100.0, 1.0, [(1.0, 1.0, 0.0)])
    assert sol.u1 + sol.u2 == pytest.approx(0.0, abs=1e-12)
    assert abs(sol.u1 - 1.0) < 0.02 and sol.u2 < -0.9
