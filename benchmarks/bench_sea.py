"""The sea's figures: the table of docs/sea.md (different boats, imperfect models, currents).

The reference simulation (`flotilla simulate`'s code) on:
- the paper's fleet in a 0.1 m/s current from each of 8 directions, under Flotilla's default
  law and under the paper's own (paper.toml);
- mixed_fleet (three hull types on a survey): each edge's largest error after settling, on the
  straight legs and in the U-turn, CyberShip II's full coupled plant under its diagonal
  controller among them;
- paper_current (0.1 m/s current and gusty wind);
- Monte Carlo through `flotilla simulate --monte-carlo` (200 draws each unless --draws): model
  error +-30 %, current 0-0.15 m/s from anywhere, both with random initial poses; then the
  largest model error and the largest current at which every draw still converges.
Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_sea.py [--draws 200] [--only directions mixed ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flotilla.common.control.controller import ControllerParams
from flotilla.common.plant.current import Current
from flotilla.common.results.metrics import edge_series, fleet_metrics
from flotilla.common.scenario.scenario import Scenario, with_current
from flotilla.common.simulation.fleet import simulate
from flotilla.launch.inputs.scenario_file import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def metrics(sc: Scenario):
    schedule = None if sc.schedule.static else sc.schedule
    return fleet_metrics(sc.formation, simulate(sc), sc.metrics.tolerance_m,
                         sc.metrics.final_window_s, schedule)


def row(label: str, m) -> str:
    settle = "never" if m.settle_time_s is None else f"{m.settle_time_s:.2f}"
    return (f"| {label} | {'yes' if m.converged else 'no'} | {settle} | "
            f"{m.final_error_m * 1000:.2f} | {m.max_error_m:.2f} |")


def directions() -> None:
    print("\n## The paper's fleet in a 0.1 m/s current\n")
    print("| current towards | converged | settle (s) | final (mm) | max (m) |")
    print("|---|:---:|---:|---:|---:|")
    paper = load_scenario("paper")
    default = dataclasses.replace(paper, gains=ControllerParams())
    for deg in range(0, 360, 45):
        print(row(f"{deg} deg, default law", metrics(with_current(default, Current(0.1, deg)))))
    for deg in (0, 90):
        print(row(f"{deg} deg, the paper's law", metrics(with_current(paper, Current(0.1, deg)))))


def mixed() -> None:
    print("\n## mixed_fleet: each edge after settling, straight legs and the U-turn\n")
    sc = load_scenario("mixed_fleet")
    rows = simulate(sc)
    m = fleet_metrics(sc.formation, rows, sc.metrics.tolerance_m, sc.metrics.final_window_s)
    print(row("mixed_fleet (whole fleet)", m).replace("| mixed", "| mixed", 1))
    path = sc.leader.path
    spans = path.turn_spans()  # type: ignore[union-attr]
    print("\n| edge (follower type) | first under 1 cm (s) | max in the U-turn (mm) | max on the "
          "last leg, 30 s on (mm) | final (mm) |")
    print("|---|---:|---:|---:|---:|")
    (t0, t1), = spans
    for s in edge_series(sc.formation, rows):
        follower = int(s.name.split("<-")[0])
        under = np.nonzero(s.position < 0.01)[0]
        first = f"{s.t[under[0]]:.1f}" if len(under) else "never"
        turn = s.position[(s.t >= t0) & (s.t <= t1)]
        leg = s.position[s.t >= t1 + 30.0]
        print(f"| {s.name} ({sc.followers[follower].hull.name}) | {first} | "
              f"{turn.max() * 1000:.1f} | {leg.max() * 1000:.2f} | "
              f"{m.edges[s.name].final_error_m * 1000:.2f} |")
    print(f"\n(the U-turn: t = {t0:.0f} to {t1:.0f} s)")


def paper_current() -> None:
    print("\n## paper_current\n")
    print("| scenario | converged | settle (s) | final (mm) | max (m) |")
    print("|---|:---:|---:|---:|---:|")
    print(row("paper_current", metrics(load_scenario("paper_current"))))


def monte_carlo(draws: int) -> None:
    print(f"\n## Monte Carlo, {draws} draws each (paper_current's fleet and law)\n")
    studies = [
        ("model error +-30 %, scenario poses", ["--model-error", "0.3", "--keep-poses"]),
        ("current 0-0.15 m/s, scenario poses", ["--current-max", "0.15", "--keep-poses"]),
        ("both, random initial poses", ["--model-error", "0.3", "--current-max", "0.15"]),
    ]
    print("| draws of | converged | settle min / median / p90 / max (s) | wall (s) |")
    print("|---|---:|---|---:|")
    for label, flags in studies:
        doc = _mc(draws, flags)
        print(f"| {label} | {_rate(doc)} | {_settles(doc)} | {doc['wall_time_s']:.0f} |")


def limits(draws: int) -> None:
    print(f"\n## The largest model error and current that every draw survives ({draws} each)\n")
    print("| draws of | converged | settle median / max (s) |")
    print("|---|---:|---|")
    for label, flag, values in (
        ("model error", "--model-error", ("0.02", "0.05", "0.1", "0.2")),
        ("current up to", "--current-max", ("0.2", "0.3", "0.4", "0.5")),
    ):
        for v in values:
            doc = _mc(draws, [flag, v, "--keep-poses"])
            print(f"| {label} {v} | {_rate(doc)} | {_settles(doc, short=True)} |")
            if doc["convergence_rate"] < 1.0:
                break


def _mc(draws: int, flags: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, "-m", "flotilla.launch", "simulate", "paper_current", "--out", tmp,
             "--force", "--monte-carlo", str(draws), *flags],
            cwd=ROOT, check=False, stdout=subprocess.DEVNULL, timeout=7200,
        )
        return json.loads((Path(tmp) / "monte_carlo.json").read_text())


def _rate(doc: dict) -> str:
    n = sum(r["converged"] for r in doc["runs"])
    return f"{n}/{doc['draws']} ({doc['convergence_rate']:.0%})"


def _settles(doc: dict, short: bool = False) -> str:
    s = sorted(r["settle_time_s"] for r in doc["runs"] if r["converged"])
    if not s:
        return "-"
    p90 = s[min(len(s) - 1, int(0.9 * len(s)))]
    if short:
        return f"{np.median(s):.1f} / {s[-1]:.1f}"
    return f"{s[0]:.1f} / {np.median(s):.1f} / {p90:.1f} / {s[-1]:.1f}"


PARTS = {"directions": directions, "mixed": mixed, "paper_current": paper_current}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--only", nargs="*", choices=[*PARTS, "montecarlo", "limits"], default=None)
    args = p.parse_args()
    chosen = args.only or [*PARTS, "montecarlo", "limits"]
    for name in chosen:
        start = time.perf_counter()
        if name == "montecarlo":
            monte_carlo(args.draws)
        elif name == "limits":
            limits(args.draws)
        else:
            PARTS[name]()
        print(f"\n({name}: {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
