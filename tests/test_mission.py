"""The mission under an operator's commands (common/mission): re-planning is C4 at every
effective time, a hold comes to rest with its heading held, a resume returns to speed,
refusals change nothing, and the plans rebuild bit for bit from the accepted commands."""

from __future__ import annotations

import copy
import math
import pathlib
import pickle

import numpy as np
import pytest

from flotilla.common.control.reference import (
    REST_SPEED,
    CirclePath,
    LinePath,
    Path,
    WaypointPath,
    advance_heading,
    initial_heading,
    leader_sample,
)
from flotilla.common.mission.commands import (
    Abort,
    Command,
    Formation,
    GoTo,
    Hold,
    Record,
    Resume,
    Speed,
    Waypoints,
    format_records,
    parse_records,
)
from flotilla.common.mission.plan import (
    HOLD_SCALES,
    Accepted,
    Fleet,
    Mission,
    Refused,
    VesselLimits,
    apply,
    reference_input,
    start,
)
from flotilla.common.mission.replay import (
    commanded,
    fleet_of,
    mission_of,
    scenario_path,
    script_records,
)
from flotilla.common.mission.state import MissionState, decode_state, encode_state, rebuild
from flotilla.common.plant.model import PAPER_PARAMS
from flotilla.common.results.metrics import edge_series
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.launch.results.files import read_record
from tests.cli_helpers import flotilla, to_toml
from tests.conftest import scenario_data

DT = 0.1
FLEET = Fleet(DT, (VesselLimits(PAPER_PARAMS, 5.0, 2.0),), ((1, (-3.0, 3.0)), (2, (-3.0, -3.0))))
LINE = LinePath((0.0, 0.0), 0.0, 1.0)
CIRCLE = CirclePath((0.0, 20.0), 20.0, 0.05)
SURVEY = WaypointPath(((0.0, 0.0), (50.0, 0.0), (50.0, 30.0), (0.0, 30.0)), 1.0)
BASES: list[Path] = [LINE, CIRCLE, SURVEY]
IDS = ["line", "circle", "survey"]


def accept(m: Mission, command: Command, step: int, lead_s: float = 0.0) -> Mission:
    out = apply(m, command, step, lead_s)
    assert isinstance(out, Accepted), out
    return out.mission


def assert_c4_at(old: Mission, new: Mission, t: float) -> None:
    """The new plan takes over at t with the old one's position and derivatives 1..4."""
    a, b = old.at(t), new.at(t)
    for n in range(5):
        for x, y in zip(a[n], b[n], strict=True):
            assert abs(x - y) <= 1e-9 * max(1.0, abs(x)), (n, a[n], b[n])
    va, vb = old.velocity_acceleration(t), new.velocity_acceleration(t)
    assert max(abs(x - y) for x, y in zip(va, vb, strict=True)) <= 1e-9


def walk(m: Mission, theta: float, t0: float, t1: float) -> tuple[float, float]:
    """The heading walked over [t0, t1] (eq. 2), and the largest |theta0'| on the way."""
    most = 0.0
    for k in range(round((t1 - t0) / DT)):
        t = t0 + k * DT
        most = max(most, abs(leader_sample(PAPER_PARAMS, m, theta, t).qd[2]))
        theta = advance_heading(PAPER_PARAMS, m, theta, t, DT)
    return theta, most


# --- C4 at every effective time -------------------------------------------------------------


SEQUENCE: list[tuple[int, Command]] = [
    (100, Speed(1.5)),
    (110, Speed(0.8)),  # mid-ramp: the new ramp starts from the old one's state
    (300, Hold()),
    (330, Resume()),  # before the stop is over
    (600, Waypoints(((120.0, 60.0), (160.0, 20.0)))),
    (900, GoTo(0.0, 0.0)),
]


@pytest.mark.parametrize("base", BASES, ids=IDS)
def test_every_command_replans_c4_at_its_effective_time(base: Path) -> None:
    m = start(FLEET, base)
    for step, command in SEQUENCE:
        new = accept(m, command, step)
        assert_c4_at(m, new, step * DT)
        m = new


@pytest.mark.parametrize("base", BASES, ids=IDS)
def test_derivatives_agree_with_finite_differences(base: Path) -> None:
    """An independent check of the chain rule and the transitions: central differences of
    each derivative order against the next."""
    m = start(FLEET, base)
    for step, command in SEQUENCE:
        m = accept(m, command, step)
    h = 1e-4
    for k in range(0, 3000, 7):
        t = 5.0123 + k * 0.05  # off the effective times, where the fifth derivative jumps
        lo, hi, mid = m.at(t - h), m.at(t + h), m.at(t)
        for n in range(4):
            scale = max(1.0, *(abs(x) for x in mid[n + 1]))
            for axis in range(2):
                fd = (hi[n][axis] - lo[n][axis]) / (2 * h)
                assert abs(fd - mid[n + 1][axis]) <= 2e-5 * scale, (t, n, axis)


# --- hold and resume ----------------------------------------------------------------------


@pytest.mark.parametrize("base", BASES, ids=IDS)
def test_hold_comes_to_rest_with_its_heading_held_and_never_raises(base: Path) -> None:
    m = start(FLEET, base)
    held = accept(m, Hold(), 250)
    theta, _ = walk(held, initial_heading(base), 0.0, 25.0)
    theta, most = walk(held, theta, 25.0, 200.0)
    rest = held.at(200.0)
    assert rest.v == (0.0, 0.0) and rest.a == rest.j == rest.s == (0.0, 0.0)
    assert math.isfinite(theta)
    assert most < 0.5  # the stop's own turn, if it straightened one, and nothing more
    end, last = walk(held, theta, 200.0, 400.0)
    assert end == theta and last == 0.0  # at rest: the heading held exactly
    # the final approach is straight, so the heading at rest is its direction (warp.py)
    seg = held.segment_at(200.0)
    v = seg.course.at(seg.warp.rates(200.0)[0]).v
    assert abs(math.remainder(theta - math.atan2(v[1], v[0]), 2 * math.pi)) < 1e-6


def test_the_heading_drift_on_a_stop_follows_its_closed_form() -> None:
    """warp.py: on a straight course sin e = sin e0 (U/U0)^(1/k) exp((d22/m22)(t - t0)/k);
    walked from a heading 0.01 rad off the line through the stop, above REST_SPEED."""
    p = PAPER_PARAMS
    k, b = p.m11 / p.m22 - 1.0, p.d22 / p.m22
    m = accept(start(FLEET, LINE), Hold(), 100)
    theta, t0 = 0.01, 10.0
    u0 = math.hypot(*m.at(t0).v)
    fine = 0.001
    t, worst, checked = t0, 0.0, 0
    while math.hypot(*m.at(t).v) > 20 * REST_SPEED:
        u = math.hypot(*m.at(t).v)
        expected = math.sin(0.01) * (u / u0) ** (1 / k) * math.exp(b * (t - t0) / k)
        if expected > 1e-12:
            worst = max(worst, abs(math.sin(theta) / expected - 1.0))
            checked += 1
        theta = advance_heading(p, m, theta, t, fine)
        t += fine
    assert checked > 100 and worst < 1e-6


@pytest.mark.parametrize("base", BASES, ids=IDS)
def test_resume_returns_to_the_mission_speed(base: Path) -> None:
    m = accept(start(FLEET, base), Speed(1.2), 50)
    m = accept(m, Hold(), 200)
    m = accept(m, Resume(), 400)
    assert m.mode == "cruise"
    t = m.segments[-1].warp.settled + 1.0
    u = math.hypot(*m.at(t).v)
    nominal = math.hypot(*m.segments[-1].course.at(m.segments[-1].warp.rates(t)[0]).v)
    assert u == pytest.approx(1.2 / m.speed * nominal, rel=1e-12)
    if isinstance(base, LinePath):
        assert u == pytest.approx(1.2, rel=1e-12)


def test_a_goto_ends_at_rest_on_its_point_and_resume_is_refused_after() -> None:
    m = accept(start(FLEET, LINE), GoTo(30.0, 40.0), 50)
    end = m.segments[-1].warp.settled
    rest = m.at(end + 1.0)
    assert rest.v == (0.0, 0.0)
    assert math.dist(rest.p, (30.0, 40.0)) < 1e-6
    out = apply(m, Resume(), round(end / DT) + 20)
    assert isinstance(out, Refused) and "goto" in out.reason


def test_a_hold_mid_turn_straightens_first() -> None:
    """On a circle nothing is straight: the stop comes after a transition to a line."""
    m = accept(start(FLEET, CIRCLE), Hold(), 100)
    t = m.segments[-1].warp.settled
    late = m.at(t - 0.5)
    assert abs(late.v[0] * late.a[1] - late.v[1] * late.a[0]) < 1e-12  # straight in the end


def test_waypoints_while_holding_wait_for_resume() -> None:
    m = accept(start(FLEET, LINE), Hold(), 100)
    rest = m.at(50.0).p
    m2 = accept(m, Waypoints(((100.0, 50.0),), speed=0.8), 500)
    assert m2.at(60.0).p == rest and m2.mode == "hold"
    m3 = accept(m2, Resume(), 600)
    assert math.hypot(*m3.at(m3.segments[-1].warp.settled + 1).v) > 0.5


def test_abort_holds_and_refuses_everything_after() -> None:
    m = accept(start(FLEET, LINE), Abort(), 100)
    assert m.mode == "abort"
    assert m.at(100.0).v == (0.0, 0.0)
    for c in (Resume(), Speed(1.0), GoTo(1.0, 1.0), Formation({1: (0.0, 5.0)}, 4.0)):
        assert isinstance(apply(m, c, 2000), Refused)


# --- refusals -----------------------------------------------------------------------------


@pytest.mark.parametrize("command", [
    Waypoints(((60.0, 5.0), (60.0, -5.0), (120.0, 0.0)), turn_radius=0.5),  # too tight
    Speed(40.0),  # more than the surge limit's share can hold
    Resume(),  # not holding
    Hold(),  # already holding (second)
    Formation({7: (0.0, 5.0)}, 4.0),  # no such vessel
    Formation({1: (-3.0, -3.0)}, 4.0),  # vessel 2's slot
], ids=["tight-turn", "too-fast", "not-holding", "held-twice", "no-vessel", "taken-slot"])
def test_a_refusal_gives_one_line_and_changes_nothing(command: Command) -> None:
    m = start(FLEET, SURVEY)
    if isinstance(command, Hold):
        m = accept(m, Hold(), 50)
    before = pickle.dumps(m)
    snapshot = copy.deepcopy(m)
    out = apply(m, command, 100)
    assert isinstance(out, Refused), out
    assert out.reason and "\n" not in out.reason
    assert pickle.dumps(m) == before and m == snapshot


def test_commands_take_effect_in_order() -> None:
    m = accept(start(FLEET, LINE), Speed(1.2), 100)
    out = apply(m, Speed(0.9), 90)
    assert isinstance(out, Refused) and "in order" in out.reason


# --- formation changes --------------------------------------------------------------------


def test_a_formation_change_waits_for_its_lead_and_for_the_change_under_way() -> None:
    m = start(FLEET, LINE)
    out = apply(m, Formation({1: (0.0, 6.0)}, 5.0), 100, lead_s=2.0)
    assert isinstance(out, Accepted) and out.step == 120
    second = apply(out.mission, Formation({2: (0.0, -6.0)}, 5.0), 121, lead_s=2.0)
    assert isinstance(second, Accepted) and second.step == 170  # after 12 s + 5 s
    schedule = second.mission.formation_schedule()
    assert schedule.slot(1, 100.0)[0] == (0.0, 6.0)
    assert schedule.slot(2, 100.0)[0] == (0.0, -6.0)
    assert schedule.slot(2, 16.9)[0] == (-3.0, -3.0)


# --- determinism, pickling, state ---------------------------------------------------------


def test_rebuilt_from_the_accepted_commands_the_mission_samples_bit_identically() -> None:
    m = start(FLEET, SURVEY)
    records = []
    for step, command in [*SEQUENCE, (1500, Formation({1: (0.0, 5.0)}, 4.0))]:
        out = apply(m, command, step, lead_s=1.0)
        assert isinstance(out, Accepted)
        records.append(Record(out.step, out.step * DT, command, out.radius_scale))
        m = out.mission
    state = decode_state(encode_state(MissionState(tuple(records))))
    again = rebuild(FLEET, SURVEY, state)
    unpickled = pickle.loads(pickle.dumps(m))
    for k in range(0, 20000, 13):
        t = k * 0.01
        assert again.at(t) == m.at(t) == unpickled.at(t)
    assert again.formation_schedule() == m.formation_schedule()


def test_the_reference_input_of_a_steady_line_is_its_drag() -> None:
    tau1, tau2 = reference_input(PAPER_PARAMS, start(FLEET, LINE), 0.0, 3.0)
    assert tau1 == pytest.approx(PAPER_PARAMS.d11 / PAPER_PARAMS.m11 * 1.0)
    assert tau2 == pytest.approx(0.0, abs=1e-12)


# --- the paper's circle: a fleet already past the share ---------------------------------------

PAPER_CIRCLES = ["paper", "real_leader_current"]
"""A circle of R = 0.7 m at 1.25 rad/s: it asks |tau2| = 1.0008 of a share of 1 (tau2_max = 2)."""


def walked_to(sc: Scenario, m: Mission, step: int) -> float:
    """The reference's heading at `step`, walked from theta0 under m (as script_records)."""
    theta = sc.leader.theta0
    for k in range(step):
        theta = advance_heading(sc.reference_model, m, theta, k * sc.dt, sc.dt)
    return theta


@pytest.mark.parametrize("name", PAPER_CIRCLES)
def test_an_abort_on_the_paper_circle_is_accepted_and_refused_only_after_an_abort(
    name: str
) -> None:
    sc = parse_scenario(scenario_data(name))
    fleet, path = fleet_of(sc), scenario_path(sc)
    before = start(fleet, path)
    theta = walked_to(sc, before, 1000)
    t_e = 1000 * sc.dt
    assert abs(reference_input(sc.reference_model, before, theta, t_e)[1]) > 0.5 * 2.0
    out = apply(before, Abort(), 1000, heading=theta)
    assert isinstance(out, Accepted) and out.step == 1000 and out.mission.mode == "abort"
    again = apply(out.mission, Abort(), 1100, heading=theta)
    assert isinstance(again, Refused) and "aborted" in again.reason
    # scripted: after a hold an abort is accepted too; after an abort nothing is
    records, refusals = script_records(sc, ((10.0, Hold()), (12.0, Abort()), (13.0, Abort()),
                                            (14.0, Resume())))
    assert [type(r.command) for r in records] == [Hold, Abort]
    assert [r.index for r in refusals] == [2, 3]
    assert all("the mission was aborted" in r.reason for r in refusals)
    assert commanded(sc, records).steps == 1200
    # its record rebuilds the same mission
    rebuilt = rebuild(fleet, path, decode_state(encode_state(MissionState(
        (Record(out.step, t_e, Abort(), out.radius_scale),)))))
    for k in range(0, 3000, 7):
        assert rebuilt.at(k * 0.01) == out.mission.at(k * 0.01)


@pytest.mark.parametrize("name", PAPER_CIRCLES)
def test_a_hold_on_the_paper_circle_asks_no_more_than_at_its_start_and_comes_to_rest(
    name: str
) -> None:
    """Accepted on its first longer straightening; the input the plan asks, walked
    independently along it, never exceeds the share or what the circle asked at t_e."""
    sc = parse_scenario(scenario_data(name))
    records, refusals = script_records(sc, ((10.0, Hold()),))
    assert refusals == () and records[0].radius_scale == HOLD_SCALES[1]
    before = start(fleet_of(sc), scenario_path(sc))
    held = mission_of(sc, records)
    t_e, dt = 10.0, sc.dt
    theta = walked_to(sc, before, 1000)
    for v in held.fleet.vessels:
        p = v.params
        at_te = reference_input(p, before, theta, t_e)
        assert abs(at_te[1]) > 0.5 * v.tau2_max  # the case: the fleet is past the share
        bound = (max(0.5 * v.tau1_max, abs(at_te[0])), max(0.5 * v.tau2_max, abs(at_te[1])))
        most = [0.0, 0.0]
        th = theta
        end = held.segments[-1].warp.settled + 10.0
        for k in range(round((end - t_e) / dt) + 1):
            t = t_e + k * dt
            tau = reference_input(p, held, th, t)
            most = [max(most[0], abs(tau[0])), max(most[1], abs(tau[1]))]
            th = advance_heading(p, held, th, t, dt)
        assert most[0] <= bound[0] * (1 + 1e-9) and most[1] <= bound[1] * (1 + 1e-9), (most, bound)
    settled = held.segments[-1].warp.settled
    rest = held.at(settled + 1.0)
    assert rest.v == rest.a == rest.j == rest.s == (0.0, 0.0)
    late = held.at(settled - 0.5)
    assert abs(late.v[0] * late.a[1] - late.v[1] * late.a[0]) < 1e-12  # stopped on a straight


def test_the_plan_of_a_hold_rebuilds_bit_identically_from_its_record() -> None:
    sc = parse_scenario(scenario_data("paper"))
    fleet, path = fleet_of(sc), scenario_path(sc)
    before = start(fleet, path)
    out = apply(before, Hold(), 1000, heading=walked_to(sc, before, 1000))
    assert isinstance(out, Accepted) and out.radius_scale == HOLD_SCALES[1]
    record = Record(out.step, out.step * sc.dt, Hold(), out.radius_scale)
    assert parse_records(format_records((record,))) == (record,)
    again = rebuild(fleet, path, decode_state(encode_state(MissionState((record,)))))
    unpickled = pickle.loads(pickle.dumps(out.mission))
    for k in range(0, 3000, 3):
        t = k * 0.01
        assert again.at(t) == out.mission.at(t) == unpickled.at(t)
        assert again.velocity_acceleration(t) == out.mission.velocity_acceleration(t)


def test_simulate_paper_with_a_hold_keeps_its_formation(tmp_path: pathlib.Path) -> None:
    """`flotilla simulate paper --commands` of a hold at 10 s, while the fleet is still
    settling (0.22 m at 10 s). Measured: no edge error after it is above its value at 10 s;
    during the straightening and the stop (11-15 s) at most 0.196 m; at rest (from 18 s) 19.7
    mm, the paper's law (kappa = 0) taking out no lateral offset where omega = 0."""
    script = tmp_path / "hold.toml"
    script.write_text(to_toml({"command": [{"at_s": 10.0, "kind": "hold"}]}))
    out = tmp_path / "run"
    r = flotilla("simulate", "paper", "--commands", str(script), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "1 accepted" in r.stdout and r.stderr == "", r.stderr
    records = parse_records((out / "commands.jsonl").read_text())
    assert records == (Record(1000, 10.0, Hold(), HOLD_SCALES[1]),)
    sc = parse_scenario(scenario_data("paper"))
    c = commanded(sc, records)
    series = edge_series(c.formation, read_record(out / "trajectory.csv", sc.dt), c.schedule)
    t = series[0].t
    err = np.max([s.position for s in series], axis=0)
    at_te = float(err[np.argmin(np.abs(t - 10.0))])
    assert err[t >= 10.0 - 1e-9].max() <= at_te < 0.25
    assert err[t >= 11.0].max() < 0.2
    assert err[t >= 18.0].max() < 0.025


@pytest.mark.parametrize("at_s", [1.0, 1.5, 2.0])
def test_a_turn_too_tight_is_still_refused_where_the_fleet_is_within_its_share(at_s: float) -> None:
    """On a line the fleet asks no tau2 at t_e: the allowance is the share, as before."""
    sc = parse_scenario(scenario_data("straight_line"))
    command = Waypoints(((10.0, 0.0), (10.0, 20.0)), turn_radius=1.5)
    records, refusals = script_records(sc, ((at_s, command),))
    assert records == () and "|tau2|" in refusals[0].reason
    assert "more than 50% of tau2_max = 2" in refusals[0].reason
