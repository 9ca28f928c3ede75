"""The controller against its own equations: eq. 9 and the reaching laws, checked numerically
by finite differences along a simulated trajectory of the paper's scenario."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flotilla.common.control import follower as follower_module
from flotilla.common.control.controller import (
    ControllerParams,
    NeighbourInput,
    OwnHeading,
    clip,
    control,
    saturate,
)
from flotilla.common.control.disturbance_estimate import DisturbanceEstimate
from flotilla.common.control.follower import (
    FollowerMemory,
    FollowerSetup,
    relative_pose,
)
from flotilla.common.formation.changes import FormationChange
from flotilla.common.plant.current import Current
from flotilla.common.plant.model import VesselState, rotate
from flotilla.common.plant.plant import plant_motion
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.simulation.vessels import follower_setup
from flotilla.common.wire.messages import StateMessage
from tests.conftest import scenario_data

H = 1e-5


def taylor(m: StateMessage, h: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple, tuple]:
    """Neighbour j's pose, velocity, acceleration at t + h from its message (cubic in h)."""
    q = tuple(
        p + h * v + h * h / 2 * a + h**3 / 6 * j
        for p, v, a, j in zip(m.pose, m.qd, m.qdd, m.qddd, strict=True)
    )
    qd = tuple(v + h * a + h * h / 2 * j for v, a, j in zip(m.qd, m.qdd, m.qddd, strict=True))
    qdd = tuple(a + h * j for a, j in zip(m.qdd, m.qddd, strict=True))
    return q, qd, qdd, m.qddd


def controller_at(
    sc: Scenario,
    setup: FollowerSetup,
    vessel: int,
    own: VesselState,
    nbr_msgs: dict[int, StateMessage],
    h: float,
    mem: FollowerMemory,
    estimate: DisturbanceEstimate | None = None,
):
    """The controller of `vessel` at t + h: own plant integrated with the step's inputs held,
    its memory's target heading moved on by h (the estimate is held over a step)."""
    nbrs = []
    t = nbr_msgs[vessel].t + h
    for e in sc.formation.in_edges[vessel]:
        q, qd, qdd, qddd = taylor(nbr_msgs[e.neighbour], h)
        offset = e.offset
        if not sc.schedule.static:
            # the neighbour's slot trajectory q_j + l_ij(t), as the follower hands it over
            (l1, l2), *ls = sc.schedule.offset(vessel, e.neighbour, t)
            offset = (l1, l2, 0.0)
            qd, qdd, qddd = (
                (a[0] + b[0], a[1] + b[1], a[2]) for a, b in zip((qd, qdd, qddd), ls, strict=True)
            )
        d = nbr_msgs[e.neighbour].diagnostics  # the crab it hands on, moved on by h
        c, cr, ca = (0.0, 0.0, 0.0) if d is None else (d.crab, d.crab_rate, d.crab_accel)
        crab = (c + h * cr + h * h / 2 * ca, cr + h * ca, ca)
        nbrs.append(NeighbourInput(e.weight, offset, relative_pose(own, q), qd, qdd, qddd,
                                   0.0, crab))
    est = mem.estimate if estimate is None else estimate
    return control(
        setup.model, setup.gains, own.theta, (own.vx, own.vy, own.omega), nbrs, sc.dt,
        mem.prev_psi, est, mem.own_heading,
    ), nbrs


def samples(sc: Scenario, rows: list[StateMessage], every: int = 37):
    by_step: dict[int, dict[int, StateMessage]] = {}
    for r in rows:
        by_step.setdefault(r.step, {})[r.vessel] = r
    for k in range(1, sc.steps, every):
        for v in sc.formation.followers:
            yield by_step[k], v


def simulate_remembering(sc: Scenario, monkeypatch: pytest.MonkeyPatch):
    """The run's messages and each follower's memory as each step began, (step, vessel) ->."""
    memories: dict[tuple[int, int], FollowerMemory] = {}
    decide = follower_module.follower_decide

    def remembering(setup, mem, step, inbox, wall=0.0, edges=None, contacts=None):
        memories[step, setup.vessel] = mem
        return decide(setup, mem, step, inbox, wall, edges, contacts)

    monkeypatch.setattr(follower_module, "follower_decide", remembering)
    rows = simulate(sc, "scalar")  # the interpreted kernel: its steps are follower_decide's
    monkeypatch.setattr(follower_module, "follower_decide", decide)
    return rows, memories


def finite_difference_check(
    sc: Scenario, monkeypatch: pytest.MonkeyPatch, exact_current: bool = False
):
    """eq. 9 and the reaching laws by central differences at states along a run, each with the
    follower's own plant and memory (exact_current: the estimate replaced by the true current,
    so that the controller's model is the plant's and psi = g2 holds exactly)."""
    rows, memories = simulate_remembering(sc, monkeypatch)
    checked = {"eq9": 0, "yaw": 0, "sliding": 0, "hybrid": 0, "s3": 0, "blend": 0}
    for msgs, v in samples(sc, rows):
        m = msgs[v]
        mem = memories.get((m.step, v))
        if mem is None:
            continue
        own = VesselState(*m.pose, *m.nu)
        setup = follower_setup(sc, v)
        gains = setup.gains
        est = None
        if exact_current:
            est = DisturbanceEstimate(sc.sea.current.velocity(m.t))
        out0, nbrs = controller_at(sc, setup, v, own, msgs, 0.0, mem, est)
        target = out0.heading
        plus = setup.plant.step(own, out0.tau1, out0.tau2, m.t, H)
        minus = setup.plant.step(own, out0.tau1, out0.tau2, m.t, -H)
        if 0.0 < target.blend < 1.0:
            continue  # the crab blended in by the slot's speed: not a law's surface
        moved = []
        for h in (H, -H):
            held = mem
            if not math.isnan(mem.own_heading.in_current):
                # its two integrations of eq. 3 move on at the rates they had at t
                gv, g0 = mem.own_heading
                held = mem._replace(own_heading=OwnHeading(gv + h * target.rates[0],
                                                           g0 + h * target.rates[1]))
            moved.append(held)
        outp, _ = controller_at(sc, setup, v, plus, msgs, H, moved[0], est)
        outm, _ = controller_at(sc, setup, v, minus, msgs, -H, moved[1], est)
        dz = (np.array(outp[2:5]) - np.array(outm[2:5])) / (2 * H)
        ds = (outp.s - outm.s) / (2 * H)
        # what the yaw feed-forward misses of the target's acceleration (0 for the neighbours'
        # heading, whose acceleration is measured; a backward difference for the own target)
        missed = target.domega - (outp.heading.omega - outm.heading.omega) / (2 * H)

        # eq. 9: z' = [w z2 + g1, -w z1 + g2, g3], g = R^T (q~'' + Lambda q~')
        w = own.omega
        _, acc = plant_motion(setup.plant, own, out0.tau1, out0.tau2, m.t)
        qdd_i = np.array(acc)
        qdd_n = sum(n.weight * np.array(n.qdd) for n in nbrs)
        qd_i = np.array(rotate(own.theta, own[3:]))
        qd_n = sum(n.weight * np.array(n.qd) for n in nbrs)
        lam = np.array(gains.lambdas)
        c, s = math.cos(own.theta), math.sin(own.theta)
        rt = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        g = rt @ (qdd_i - qdd_n + lam * (qd_i - qd_n))
        # q~_3 is taken against the target heading, whose acceleration is domega - missed
        g[2] += qdd_n[2] - (target.domega - missed) + lam[2] * (qd_n[2] - target.omega)
        z1, z2 = out0.z1, out0.z2
        expected = np.array([w * z2 + g[0], -w * z1 + g[1], g[2]])
        assert dz == pytest.approx(expected, rel=1e-5, abs=1e-5)
        dz[2] -= missed  # the laws below hold for the target as the controller states it
        if exact_current or sc.sea.current.speed_m_s == 0.0:
            assert out0.psi == pytest.approx(g[1], rel=1e-9, abs=1e-9)  # psi = g2 (eq. 12)
        checked["eq9"] += 1

        # which law: the turn rate past the threshold, and the band where the laws are blended
        # (by the lesser of that and the surge law's hold on s, |alpha| m22/m11 past it)
        turn = abs(w if gains.law_switch == "own" else qd_n[2]) - gains.singularity_eps
        m11, m22 = setup.model.m11, setup.model.m22
        alpha = (-(m11 / m22) * w + (gains.lambdas[1] - gains.lambdas[0]) * s * c
                 if gains.equivalent_control == "exact" else -(m11 / m22) * w)
        hold = abs(alpha) * m22 / m11 - gains.singularity_eps
        if turn >= 0.0 and 0.0 <= min(turn, hold) < gains.switch_blend:
            checked["blend"] += 1
            continue
        d = out0
        tau2_free = abs(d.tau2) < gains.tau2_max - 1e-9
        if d.law == "sliding" and tau2_free:
            # yaw law (13): z3' = -k2 sat(z3)
            assert dz[2] == pytest.approx(
                -gains.k2 * saturate(d.z3, gains.boundary_layer), abs=1e-5
            )
            checked["yaw"] += 1
        if d.law == "hybrid" and tau2_free:
            # hybrid yaw: s3 = z3 + kappa z2, s3' = -k2 sat(s3) (kappa = 0: the paper's (13))
            s3 = d.z3 + gains.kappa * d.z2
            assert dz[2] + gains.kappa * dz[1] == pytest.approx(
                -gains.k2 * saturate(s3, gains.boundary_layer), abs=1e-5
            )
            checked["s3"] += 1
        if abs(d.tau1) < gains.tau1_max - 1e-9:
            if d.law == "sliding":
                # equivalent control (18)-(19): s' = -k1 sat(s)
                assert ds == pytest.approx(
                    -gains.k1 * saturate(d.s, gains.boundary_layer), abs=2e-4
                )
                checked["sliding"] += 1
            else:
                # hybrid law: s = z1, u1 = -k1 sat(z1), so z1' = w z2 - k1 sat(z1) by eq. 9
                assert dz[0] == pytest.approx(
                    w * z2 - gains.k1 * saturate(d.z1, gains.boundary_layer), abs=1e-5
                )
                checked["hybrid"] += 1
    return checked


def test_eq9_and_reaching_laws_along_the_paper_trajectory(paper: Scenario, monkeypatch) -> None:
    checked = finite_difference_check(paper, monkeypatch)
    assert checked["eq9"] > 300 and checked["yaw"] > 300 and checked["sliding"] > 200


@pytest.mark.parametrize("name", ["straight_line", "large_fleet"])
def test_lateral_law_and_the_blend_along_other_scenarios(name: str, monkeypatch) -> None:
    """kappa > 0 switched on the reference's turn rate: s3' = -k2 sat(s3) on the hybrid
    branch (straight_line is hybrid throughout), the paper's laws elsewhere, blended between."""
    sc = parse_scenario(scenario_data(name), name)
    assert sc.gains.kappa > 0 and sc.gains.law_switch == "reference"
    checked = finite_difference_check(sc, monkeypatch)
    assert checked["eq9"] > 300 and checked["s3"] > 100 and checked["hybrid"] > 100
    if name == "large_fleet":
        assert checked["sliding"] > 100 and checked["yaw"] > 100 and checked["blend"] > 5


def test_eq9_and_the_laws_hold_while_the_formation_changes(paper: Scenario, monkeypatch) -> None:
    """With moving slots, z of eq. 5 is taken against q_j + l_ij(t): its finite differences
    still match eq. 9 with the offsets' derivatives in Q', Q'' and Q''', and the laws hold."""
    change = FormationChange(4.0, 6.0, {1: (0.0, 3.0), 2: (0.0, 6.0), 3: (0.0, -3.0),
                                         4: (0.0, -6.0)})
    sc = dataclasses.replace(paper, formation_changes=(change,), duration=12.0)
    checked = finite_difference_check(sc, monkeypatch)
    assert checked["eq9"] > 100 and checked["sliding"] > 50 and checked["yaw"] > 50


def test_eq9_with_unequal_lambdas(paper: Scenario, monkeypatch) -> None:
    """(9)-(12) hold for any diagonal Lambda; the paper's expansion assumed lambda1 = lambda2."""
    gains = dataclasses.replace(paper.gains, lambdas=(1.5, 3.0, 2.0))
    checked = finite_difference_check(dataclasses.replace(paper, gains=gains), monkeypatch)
    assert checked["eq9"] > 300 and checked["sliding"] > 200


@pytest.mark.parametrize("towards_deg", [0.0, 135.0, 250.0])
def test_the_default_law_reaches_its_surfaces_in_a_current(
    paper: Scenario, towards_deg: float, monkeypatch
) -> None:
    """Flotilla's default law (own target heading, estimate) on the paper's fleet in a 0.1 m/s
    current: eq. 9 and every reaching law by finite differences, with the true current in the
    controller's model (its estimate converges to it, test_disturbance_estimate.py)."""
    sc = dataclasses.replace(
        paper, gains=ControllerParams(), duration=20.0,
        sea=dataclasses.replace(paper.sea, current=Current(0.1, towards_deg)),
    )
    checked = finite_difference_check(sc, monkeypatch, exact_current=True)
    assert checked["eq9"] > 200 and checked["sliding"] > 100 and checked["yaw"] > 100


def test_hybrid_law_below_the_singularity_threshold(paper: Scenario) -> None:
    nb = NeighbourInput(
        1.0, (3.0, 3.0, 0.0), (2.0, 2.5, 0.1), (0.9, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    )
    slow = control(paper.model, paper.gains, 0.1, (0.8, 0.0, 0.05), [nb], paper.dt)
    fast = control(paper.model, paper.gains, 0.1, (0.8, 0.0, 0.5), [nb], paper.dt)
    assert (slow.law, slow.s) == ("hybrid", slow.z1)
    assert fast.law == "sliding"


def test_actuator_limits_clip_the_inputs(paper: Scenario) -> None:
    nb = NeighbourInput(
        1.0, (3.0, 3.0, 0.0), (-30.0, 20.0, 3.0), (0.0, 0.0, 0.0), (20.0, 0.0, 9.0), (0.0, 0.0, 0.0)
    )
    out = control(paper.model, paper.gains, 0.0, (0.0, 0.0, 0.0), [nb], paper.dt)
    assert abs(out.tau1) == paper.gains.tau1_max
    assert abs(out.tau2) == paper.gains.tau2_max
    free = dataclasses.replace(paper.gains, tau1_max=math.inf, tau2_max=math.inf)
    out = control(paper.model, free, 0.0, (0.0, 0.0, 0.0), [nb], paper.dt)
    assert abs(out.tau1) > paper.gains.tau1_max


def test_pure_sign_without_boundary_layer() -> None:
    assert saturate(1e-9, 0.0) == 1.0 and saturate(-1e-9, 0.0) == -1.0
    assert saturate(0.01, 0.05) == pytest.approx(0.2)
    assert saturate(3.0, 0.05) == 1.0


@pytest.mark.parametrize("limit", [1.0, 2.0, 5.0, math.inf])
def test_clip_is_max_of_min_to_the_bit(limit: float) -> None:
    values = [math.nan, math.inf, -math.inf, 0.0, -0.0, limit, -limit, 1e-300, -7.5, 0.3]
    for x in values:
        want = max(-limit, min(limit, x))
        got = clip(x, limit)
        assert math.copysign(1.0, got) == math.copysign(1.0, want) and got == want, (x, limit)
        sat = max(-1.0, min(1.0, x / limit)) if limit < math.inf else None
        if sat is not None:
            assert saturate(x, limit) == sat, (x, limit)


def test_reference_switch_looks_at_the_neighbours_turn_rate(paper: Scenario) -> None:
    gains = dataclasses.replace(paper.gains, kappa=1.0, law_switch="reference", switch_blend=0.0)

    def nb(turn: float) -> NeighbourInput:
        return NeighbourInput(
            1.0, (3.0, 3.0, 0.0), (2.0, 2.5, 0.1), (0.9, 0.0, turn), (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
        )

    # own omega turning, reference straight: hybrid; both turning: sliding
    assert control(paper.model, gains, 0.1, (0.8, 0.0, 0.5), [nb(0.0)], paper.dt).law == "hybrid"
    assert control(paper.model, gains, 0.1, (0.8, 0.0, 0.5), [nb(0.5)], paper.dt).law == "sliding"
    # own omega still, reference turning: the surge law has no hold on s (|alpha| m22/m11 =
    # |omega_i| < singularity_eps), and the hybrid law takes over, in either form of it
    for form in ("exact", "paper"):
        still = dataclasses.replace(gains, equivalent_control=form)
        out = control(paper.model, still, 0.1, (0.8, 0.0, 0.05), [nb(0.5)], paper.dt)
        assert out.law == "hybrid", form
    # kappa = 0 on the hybrid branch is the paper's yaw law (13) to the bit
    paper_law = control(paper.model, paper.gains, 0.1, (0.8, 0.0, 0.05), [nb(0.0)], paper.dt)
    k0 = dataclasses.replace(gains, kappa=0.0, law_switch="own")
    assert control(paper.model, k0, 0.1, (0.8, 0.0, 0.05), [nb(0.0)], paper.dt) == paper_law
    # kappa > 0 turns a vessel left of its slot (z2 > 0 in its frame) to the right
    left = NeighbourInput(1.0, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.5, 0.0, 0.0),
                          (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    out = control(paper.model, gains, 0.0, (0.5, 0.0, 0.0), [left], paper.dt)
    assert out.law == "hybrid" and out.z2 > 0 and out.tau2 < 0


def test_the_papers_surge_law_holds_off_where_the_vessel_does_not_turn(paper: Scenario) -> None:
    """equivalent_control = "paper" divides by the vessel's own omega (eq. 19): with the switch
    on the reference's turn rate, a vessel at rest under a turning reference used to divide by
    zero. Where omega is zero the surge law has no hold on s, and the hybrid law takes over,
    as the exact form does where its alpha is zero."""
    gains = dataclasses.replace(paper.gains, equivalent_control="paper", law_switch="reference")
    turning = NeighbourInput(1.0, (3.0, 3.0, 0.0), (2.0, 2.5, 0.1), (0.9, 0.0, 1.25),
                             (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    at_rest = control(paper.model, gains, 0.1, (0.0, 0.0, 0.0), [turning], paper.dt)
    assert at_rest.law == "hybrid" and math.isfinite(at_rest.tau1)
    turning_too = control(paper.model, gains, 0.1, (0.8, 0.0, 0.5), [turning], paper.dt)
    assert turning_too.law == "sliding"
    sc = dataclasses.replace(paper, gains=gains)  # the whole run, from rest: no exception
    assert all(math.isfinite(m.diagnostics.tau1) for m in simulate(sc) if m.diagnostics)


def test_blend_makes_the_inputs_continuous_across_the_switch(paper: Scenario) -> None:
    """Sweeping the reference's turn rate through singularity_eps: without a blend the inputs
    jump where the law changes; with one they move by no more than the sweep's step allows."""

    def inputs(blend: float) -> np.ndarray:
        gains = dataclasses.replace(paper.gains, kappa=1.0, law_switch="reference",
                                    switch_blend=blend)
        out = []
        for turn in np.linspace(0.05, 0.4, 3501):
            nb = NeighbourInput(1.0, (3.0, 3.0, 0.0), (2.9, 3.1, 0.02), (0.9, 0.05, turn),
                                (0.0, 0.3, 0.0), (0.0, 0.0, 0.0))
            r = control(paper.model, gains, 0.05, (0.9, 0.01, 0.3), [nb], paper.dt)
            out.append((r.tau1, r.tau2))
        return np.array(out)

    hard = np.abs(np.diff(inputs(0.0), axis=0)).max()
    soft = np.abs(np.diff(inputs(0.2), axis=0)).max()
    assert hard > 0.05
    assert soft < 0.01
