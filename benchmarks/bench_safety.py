"""Benchmark: the safety filter (common.safety; docs/safety.md): what it costs a vessel-step,
how often it acts, and what it keeps clear, on the bundled encounters and on a Monte Carlo of
random starts in a small box. Every time also in units of the calibration loop
(benchmarks/report.py). Asserts nothing.

    .venv/bin/python benchmarks/bench_safety.py [--draws 200]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from report import calibration_s

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(Path.home() / ".cache" / "flotilla" / "numba"))

from flotilla.common.plant.model import VesselParams, VesselState  # noqa: E402
from flotilla.common.results.metrics import fleet_metrics  # noqa: E402
from flotilla.common.results.record import Track, merge_tracks  # noqa: E402
from flotilla.common.safety.filter import FilterParams, safety_filter  # noqa: E402
from flotilla.common.safety.sensing import NO_NOISE, vessel_contact  # noqa: E402
from flotilla.common.scenario.montecarlo import PoseBox, draw_initial_poses  # noqa: E402
from flotilla.common.scenario.parse import parse_scenario  # noqa: E402
from flotilla.common.scenario.scenario import Scenario, with_initial_poses  # noqa: E402
from flotilla.common.simulation.batch import batch_tracks  # noqa: E402
from flotilla.common.simulation.fleet import simulate, simulate_records  # noqa: E402
from tests.conftest import scenario_data  # noqa: E402
from tests.test_collisions import scenario  # noqa: E402

ENCOUNTERS = ("crossing", "head_on", "column_reversal", "survey_buoy")


def follower_distances(track: Track) -> np.ndarray:
    """(steps, n, n) the followers' distances, inf on the diagonal."""
    p = track.pose[:, 1:, :2]
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
    n = d.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return d


def track_of(sc: Scenario) -> Track:
    return merge_tracks([r.track for r in simulate_records(sc)])


def filter_calls(cal: float) -> None:
    """safety_filter alone, interpreted: the cost of each of its paths."""
    p, f = VesselParams(), FilterParams(on=True)
    s = VesselState(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)

    def contacts(r: float, k: int) -> list[Any]:
        return [vessel_contact(j, True, VesselState(r * math.cos(a), r * math.sin(a), a + math.pi,
                                                     0.8, 0.0, 0.0), 0.0, NO_NOISE)
                for j, a in enumerate(np.linspace(-0.6, 0.6, k), start=2)]

    cases = {
        "no contact": [],
        "3 contacts, all clear": contacts(4.0, 3),
        "1 contact, active (the program solved)": contacts(2.5, 1),
        "3 contacts, active": contacts(2.5, 3),
        "3 contacts, infeasible (fallback)": contacts(1.5, 3),
    }
    print(f"\n{'safety_filter, interpreted':<42} | {'us/call':>8} | {'(cal 1e-6)':>10} | status")
    for name, cs in cases.items():
        n = 2000
        start = time.perf_counter()
        for _ in range(n):
            out = safety_filter(p, f, 5.0, 2.0, s, cs, 0.0, 1.2, 0.0)
        us = (time.perf_counter() - start) / n * 1e6
        print(f"{name:<42} | {us:8.1f} | {us / cal:10.0f} | {out.status}")


def per_vessel_step(cal: float) -> None:
    """The whole step with the filter and without it, both engines, on `crossing`: the best of
    five runs each, taken in turns."""
    print(f"\n{'crossing, 30 s, 4 followers':<30} | {'filter':>6} | {'us/vessel-step':>14} | "
          f"{'(cal 1e-6)':>10}")
    for engine in ("scalar", "compiled"):
        runs = {on: scenario("crossing", safety={"filter": on}) for on in (False, True)}
        best = {on: math.inf for on in runs}
        for sc in runs.values():
            simulate(sc, engine)  # warm (numba's cache)
        for _ in range(5):
            for on, sc in runs.items():
                start = time.perf_counter()
                simulate(sc, engine)
                best[on] = min(best[on], time.perf_counter() - start)
        for on, sc in runs.items():
            us = best[on] / ((sc.steps + 1) * 4) * 1e6
            print(f"{engine:<30} | {'on' if on else 'off':>6} | {us:14.2f} | {us / cal:10.1f}")


def encounters() -> None:
    print(f"\n{'scenario':<16} | {'closest (on)':>12} | {'closest (off)':>13} | "
          f"{'settle on/off':>15} | {'final':>9} | {'active':>7} | {'fallback':>8}")
    for name in ENCOUNTERS:
        sc, off = scenario(name), scenario(name, safety={"filter": False})
        on_track, off_track = track_of(sc), track_of(off)
        msgs = [m for m in simulate(sc) if m.vessel != 0]
        status = np.array([m.diagnostics.safety_status for m in msgs])  # type: ignore[union-attr]
        m_on = fleet_metrics(sc.formation, on_track, sc.metrics.tolerance_m,
                             sc.metrics.final_window_s, None if sc.schedule.static else sc.schedule)
        m_off = fleet_metrics(off.formation, off_track, off.metrics.tolerance_m,
                              off.metrics.final_window_s,
                              None if off.schedule.static else off.schedule)
        settle = f"{m_on.settle_time_s or math.nan:.2f}/{m_off.settle_time_s or math.nan:.2f} s"
        print(f"{name:<16} | {follower_distances(on_track).min():10.3f} m | "
              f"{follower_distances(off_track).min():11.3f} m | {settle:>15} | "
              f"{m_on.final_error_m * 1e3:6.3f} mm | {100 * (status > 0).mean():6.2f}% | "
              f"{int((status == 2).sum()):8d}")
        if sc.safety.obstacles:
            for k, o in enumerate(sc.safety.obstacles):
                for label, tr in (("on", on_track), ("off", off_track)):
                    p = tr.pose[:, 1:, :2]
                    gap = np.linalg.norm(p - np.array([o.x, o.y]), axis=-1).min() - o.radius_m
                    print(f"  obstacle {k}, filter {label}: closest hull centre "
                          f"{gap:.3f} m from its edge (needs {sc.safety.hull_radius_m + 0.1:.1f})")


def monte_carlo(draws: int, duration: float, cal: float) -> None:
    data = scenario_data("crossing")
    data["duration"] = duration
    sc = parse_scenario(data, "crossing")
    box = PoseBox(-2.0, 2.0, -2.0, 2.0, -math.pi, math.pi)
    runs = [with_initial_poses(sc, p)
            for p in draw_initial_poses(sorted(sc.followers), box, seed=0, draws=draws)]
    list(batch_tracks(runs[:1]))  # warm
    start = time.perf_counter()
    closest, starts, converged = [], [], 0
    for track in batch_tracks(runs):
        converged += fleet_metrics(sc.formation, track, 0.1, 5.0).converged
        d = follower_distances(track)
        closest.append(float(d.min()))
        starts.append(float(d[0].min()))
    wall = time.perf_counter() - start
    closest_a, starts_a = np.array(closest), np.array(starts)
    clear = starts_a >= 0.5
    worst = closest_a[clear].min()
    bad = np.flatnonzero(clear & (closest_a < 0.5))
    print(f"\nMonte Carlo, crossing's fleet, {draws} draws in a 4 m x 4 m box (--box -2 2 -2 2, "
          f"headings any), {duration:g} s: {wall:.1f} s ({wall / cal:.0f} cal)")
    print(f"  converged {converged}/{draws}; {int((~clear).sum())} draws start with a pair "
          f"closer than 0.5 m")
    print(f"  of the {int(clear.sum())} that start clear: closest {worst:.3f} m; "
          f"{len(bad)} come closer than 0.5 m (draws {', '.join(map(str, bad)) or 'none'}: "
          f"{', '.join(f'{closest_a[i]:.3f}' for i in bad)} m, starting "
          f"{', '.join(f'{starts_a[i]:.3f}' for i in bad)} m apart)")
    print(f"  closest approach over all draws: min {closest_a.min():.3f}, median "
          f"{np.median(closest_a):.3f} m")


def sensing_impaired() -> None:
    print("\ncrossing under an impaired sensor: closest pair of followers")
    cases = {
        "exact, 10 Hz": {},
        "2 Hz": {"rate_hz": 2.0},
        "latency 100 ms": {"latency_ms": 100.0},
        "noise 2 cm, 5 cm/s": {"noise_m": 0.02, "noise_mps": 0.05},
        "30 % of samples lost": {"dropout": 0.3},
        "all of them": {"latency_ms": 100.0, "noise_m": 0.02, "noise_mps": 0.05, "dropout": 0.3},
    }
    for name, sensing in cases.items():
        sc = scenario("crossing", sensing=sensing)
        print(f"  {name:<22} {follower_distances(track_of(sc)).min():.3f} m")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=200)
    args = ap.parse_args()
    cal = calibration_s()
    print(f"calibration loop: {cal * 1e3:.0f} ms (times below also in units of it)")
    filter_calls(cal)
    per_vessel_step(cal)
    encounters()
    sensing_impaired()
    for duration in (30.0, 45.0):
        monte_carlo(args.draws, duration, cal)


if __name__ == "__main__":
    main()
