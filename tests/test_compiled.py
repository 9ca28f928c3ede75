"""The compiled engine (common.simulation.compiled) against the interpreted one: the same kernel,
the same numbers, on every branch of the law; and what it does not model, left to the reference.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla.common.control.controller import control
from flotilla.common.kernel import KERNEL
from flotilla.common.plant.model import rk4_stages
from flotilla.common.results.record import merge_tracks
from flotilla.common.safety import filter as safety_filter_module
from flotilla.common.safety.filter import safety_filter
from flotilla.common.scenario.montecarlo import PoseBox, draw_initial_poses
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario, with_initial_poses
from flotilla.common.simulation import fleet, plan, vessels
from flotilla.common.simulation.batch import batch_tracks
from flotilla.common.simulation.compiled import STATUS_CODE, kernel_hash
from flotilla.common.simulation.fleet import simulate_records, simulate_steps
from flotilla.common.wire.messages import StateMessage
from tests.cli_helpers import flotilla, variant
from tests.conftest import scenario_data

Steps = list[Mapping[int, StateMessage]]


def scenario(name: str, duration: float, **tables: dict[str, Any] | list[Any]) -> Scenario:
    """Bundled scenario `name`, shortened to `duration`, with its tables updated (an array of
    tables, such as [[fault]], set)."""
    data = scenario_data(name)
    data["duration"] = duration
    for table, values in tables.items():
        if isinstance(values, list):
            data[table] = values
        else:
            data.setdefault(table, {}).update(values)
    return parse_scenario(data, name)


def floats(m: StateMessage) -> list[float]:
    d = m.diagnostics
    return [m.t, *m.pose, *m.nu, *m.qd, *m.qdd, *m.qddd,
            *([] if d is None else [x for x in d if not isinstance(x, str)])]


def assert_same_run(a: Steps, b: Steps) -> float:
    """Every message of every step alike: the same vessels, steps and laws, and every float
    within 1e-9 (NaN where the other is NaN). Returns the largest difference."""
    assert len(a) == len(b)
    worst = 0.0
    for sa, sb in zip(a, b, strict=True):
        assert list(sa) == list(sb)
        for v, ma in sa.items():
            mb = sb[v]
            assert (ma.vessel, ma.step) == (mb.vessel, mb.step)
            la = None if ma.diagnostics is None else ma.diagnostics.law
            lb = None if mb.diagnostics is None else mb.diagnostics.law
            assert la == lb, (ma.step, v)
            for x, y in zip(floats(ma), floats(mb), strict=True):
                if math.isnan(x) and math.isnan(y):
                    continue
                worst = max(worst, abs(x - y))
    assert worst <= 1e-9, worst
    return worst


# Each case reaches a branch of the law the others may not (law codes and limits checked below).
CASES = {
    "paper: the paper's law, sliding and hybrid": lambda: scenario("paper", 12.0),
    "paper's equivalent control (eqs. 18-19)": lambda: scenario(
        "paper", 8.0, controller={"equivalent_control": "paper"}
    ),
    "own law switch, blended, no kappa": lambda: scenario(
        "paper", 8.0, controller={"law_switch": "own", "kappa": 0.0, "switch_blend": 0.2}
    ),
    "saturated inputs": lambda: scenario(
        "paper", 8.0, controller={"tau1_max": 1.2, "tau2_max": 0.3}
    ),
    "a sinusoidal disturbance": lambda: scenario(
        "paper", 8.0, disturbance={"kind": "sinusoidal", "amplitude": [0.2, 0.1, 0.05],
                                   "frequency_hz": 0.2}
    ),
    "a random disturbance, each vessel its own": lambda: scenario(
        "straight_line", 8.0, disturbance={"kind": "random", "bound": [0.2, 0.1, 0.05]}
    ),
    "Flotilla's default law, estimate and own heading": lambda: scenario("straight_line", 10.0),
    "a crossing": lambda: scenario("crossing", 8.0),
    "moving slots (formation changes)": lambda: scenario("survey_formations", 40.0),
    "a larger fleet, seven deep": lambda: scenario("large_fleet", 6.0),
    "vessel types: CyberShip II's full hull, per-type gains": lambda: scenario(
        "mixed_fleet", 12.0
    ),
    "a current and gusty wind on hull plants": lambda: scenario("paper_current", 10.0),
    "a model error of 30 %": lambda: scenario("paper", 8.0, plant={"error": 0.3}),
    "lossy links: stale, lost, re-weighted, hold": lambda: scenario(
        "paper", 8.0, network={"loss": 0.6, "lost_after_s": 0.1}
    ),
    "delays with jitter, duplicates and reordering": lambda: scenario(
        "straight_line", 8.0, network={"delay_ms": 60.0, "jitter_ms": 40.0, "duplicate": 0.2,
                                       "reorder": 0.2, "reorder_ms": 30.0}
    ),
    "the safety filter: head on, turning to starboard": lambda: scenario("head_on", 12.0),
    "the safety filter: a noisy, lossy, late sensor, a buoy, the fallback": lambda: scenario(
        "head_on", 12.0, sensing={"noise_m": 0.02, "noise_mps": 0.05, "dropout": 0.3,
                                  "latency_ms": 100.0, "rate_hz": 5.0},
        obstacle=[{"center": [0.0, 2.5], "radius_m": 0.3}],
    ),
    "the safety filter: slots that cross": lambda: scenario("column_reversal", 30.0),
    "delay compensation, a burst, a cut": lambda: scenario(
        "paper", 8.0, network={"delay_ms": 80.0, "compensate": True,
                               "burst": {"p_enter": 0.05, "p_exit": 0.3}},
        fault=[{"vessel": 2, "kind": "cut", "at_s": 3.0, "duration_s": 1.5}],
    ),
    "delay compensation seven deep: the leader's exact model and the followers'": lambda: (
        scenario("large_fleet", 6.0, network={"delay_ms": 100.0, "jitter": "uniform",
                                              "jitter_ms": 20.0, "loss": 0.3,
                                              "compensate": True})
    ),
}


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[Scenario, Steps, Steps]]:
    out = {}
    for name, make in CASES.items():
        sc = make()
        assert plan.unsupported(sc) is None, name
        out[name] = (sc, list(simulate_steps(sc, "compiled")), list(simulate_steps(sc, "scalar")))
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_equals_interpreted(runs: dict[str, tuple[Scenario, Steps, Steps]],
                                     case: str) -> None:
    _, compiled, scalar = runs[case]
    assert assert_same_run(compiled, scalar) == 0.0  # the same arithmetic: to the bit


def test_the_cases_reach_every_branch(runs: dict[str, tuple[Scenario, Steps, Steps]]) -> None:
    """Both laws, the blend between them, both inputs at their limits; and over impaired links
    every status a neighbour can have, a message held back behind a newer one, and a follower
    that has heard no one and holds."""
    laws, blended, saturated, statuses, late = set(), False, set(), set(), False
    filtered: set[float] = set()
    for sc, compiled, _ in runs.values():
        links = plan.link_tables(sc, len(sc.formation.vessels))
        statuses |= set(np.unique(links.status).tolist())
        k = np.arange(sc.steps + 1)
        late |= bool((links.newest < k - 1).any())  # a link that delivers an older message
        for sent in compiled:
            for v, m in sent.items():
                d = m.diagnostics
                if d is None:
                    continue
                laws.add(d.law)
                filtered.add(d.safety_status)
                g = sc.gains_of(v)
                if abs(d.tau1) == g.tau1_max:
                    saturated.add("tau1")
                if abs(d.tau2) == g.tau2_max:
                    saturated.add("tau2")
                # law_switch "own": the sliding law blends in over |w| - eps in (0, blend)
                turn = abs(m.nu[2]) - g.singularity_eps
                blended |= g.law_switch == "own" and d.law == "sliding" and turn < g.switch_blend
    assert laws == {"sliding", "hybrid", "hold"}
    assert saturated == {"tau1", "tau2"} and blended
    assert statuses == set(STATUS_CODE.values()) and late
    assert filtered == {0.0, 1.0, 2.0}  # the filter passing on, active, in fallback


def test_a_plant_of_its_own_kind_is_left_to_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """A plant the kernel does not know (a user's own, through plant.Plant) runs interpreted."""

    class Own:  # eq. 1 behind a class of its own
        def __init__(self, plant: Any) -> None:
            self.plant = plant

        def __getattr__(self, name: str) -> Any:
            return getattr(self.plant, name)

    real = vessels.follower_setup
    monkeypatch.setattr(plan, "follower_setup",
                        lambda s, v: dataclasses.replace(real(s, v), plant=Own(real(s, v).plant)))
    sc = scenario("paper", 1.0)
    assert plan.unsupported(sc) == "a plant of its own kind"
    assert_same_run(list(simulate_steps(sc)), list(simulate_steps(sc, "scalar")))


def test_a_run_that_leaves_the_bounds_is_finished_by_the_reference(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The compiled loop stops at the first state or message outside the plausibility bounds;
    the reference takes the run from there (its neighbour views drop the message, its follower
    holds), and the whole run is still the reference's."""
    sc = scenario("paper", 6.0)
    real = plan.bounds_of(sc)
    tight = dataclasses.replace(real, x=(-4.0, 4.0))  # vessel 2 crosses x = -4 m at about 3 s
    for module in (plan, fleet):
        monkeypatch.setattr(module, "bounds_of", lambda _sc: tight)
    stopped = [len(rows) for _, _, rows in plan.compiled_blocks(sc, 10_000)]
    assert 0 < sum(stopped) < sc.steps + 1
    compiled, scalar = list(simulate_steps(sc)), list(simulate_steps(sc, "scalar"))
    assert any(m.diagnostics is not None and m.diagnostics.law == "hold"
               for sent in scalar for m in sent.values())
    assert assert_same_run(compiled, scalar) == 0.0


def test_every_kernel_function_is_in_the_hash(monkeypatch: pytest.MonkeyPatch) -> None:
    assert control in KERNEL and rk4_stages in KERNEL and safety_filter in KERNEL
    before = kernel_hash()
    assert kernel_hash() == before and len(before) == 16
    # a module constant a kernel function reads is compiled into it: the hash must see it
    monkeypatch.setattr(safety_filter_module, "DEFLECTION_SLACK",
                        safety_filter_module.DEFLECTION_SLACK * 2)
    assert kernel_hash() != before


def test_a_plan_lent_to_a_draw_is_the_draw_s_own_plan() -> None:
    sc = scenario("survey_formations", 20.0)
    box = PoseBox(-5.0, 5.0, -5.0, 5.0, -1.0, 1.0)
    first, second = (with_initial_poses(sc, p)
                     for p in draw_initial_poses(sorted(sc.followers), box, seed=1, draws=2))
    lent = plan.fleet_plan(second, (first, plan.fleet_plan(first)))
    own = plan.fleet_plan(second)
    assert_same_arrays(lent, own)


def assert_same_arrays(a: Any, b: Any, name: str = "") -> None:
    """Dataclasses of arrays and values, field by field, alike."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name + f.name)
        elif dataclasses.is_dataclass(x):
            assert_same_arrays(x, y, f"{name}{f.name}.")
        else:
            assert x == y, name + f.name


def test_every_draw_of_a_batch_is_its_own_simulate_run() -> None:
    sc = scenario("straight_line", 15.0)
    box = PoseBox(-5.0, 5.0, -5.0, 5.0, -1.0, 1.0)
    draws = [with_initial_poses(sc, p)
             for p in draw_initial_poses(sorted(sc.followers), box, seed=4, draws=4)]
    for draw, track in zip(draws, batch_tracks(draws), strict=True):
        ref = merge_tracks([r.track for r in simulate_records(draw, "scalar")])
        np.testing.assert_array_equal(track.pose, ref.pose)
        np.testing.assert_array_equal(track.t, ref.t)
        assert track.vessels == ref.vessels and (track.steps == ref.steps).all()


def test_monte_carlo_gives_the_same_draws_on_either_engine(tmp_path: Path) -> None:
    path = variant(tmp_path, "straight_line", duration=12.0)
    docs = {}
    for engine in ("compiled", "scalar"):
        out = tmp_path / engine
        r = flotilla("simulate", str(path), "--monte-carlo", "6", "--engine", engine,
                     "--out", str(out))
        assert r.returncode in (0, 1), r.stderr
        assert "6/6 draws" in r.stderr  # the progress, on stderr
        docs[engine] = json.loads((out / "monte_carlo.json").read_text())
    assert docs["compiled"]["engine"] == "compiled"
    for a, b in zip(docs["compiled"]["runs"], docs["scalar"]["runs"], strict=True):
        assert (a.pop("engine"), b.pop("engine")) == ("compiled", "scalar")
        assert a == b
    from PIL import Image

    with Image.open(tmp_path / "compiled" / "monte_carlo.png") as im:  # the study's picture
        assert im.size == (1600, 1000)


def test_a_real_leader_sensed_by_its_followers_is_left_to_the_reference() -> None:
    """A real leader is a vessel that feeds back, not column 0's messages computed ahead: the
    interpreted steps run it, the followers' sensing of it with them (tests/test_real_leader.py's
    crossing); the compiled engine gives the same run."""
    sc = scenario("straight_line", 6.0, leader={"kind": "vessel"},
                  follower=[{"id": 1, "slot": [2.0, -3.0], "pose": [2.5, 3.0, -math.pi / 2],
                             "neighbours": [0]}])
    assert sc.safety.filter.on and plan.unsupported(sc) == "a real leader vessel"
    compiled, scalar = list(simulate_steps(sc)), list(simulate_steps(sc, "scalar"))
    assert assert_same_run(compiled, scalar) == 0.0
    assert any(m.diagnostics is not None and m.diagnostics.safety_status == 1.0
               and m.diagnostics.safety_contact == 0.0 for sent in scalar for m in sent.values())
