"""The files every run mode writes: trajectory.csv, metrics.json, and the terminal table."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from common.config import Scenario
from common.messages import Diagnostics, StateMessage
from common.metrics import FleetMetrics, fleet_metrics

COLUMNS = (
    "t",
    "vessel",
    "x",
    "y",
    "theta",
    "vx",
    "vy",
    "omega",
    "tau1",
    "tau2",
    "z1",
    "z2",
    "z3",
    "s",
    "law",
)


def trajectory_row(m: StateMessage) -> list[str]:
    # repr() of a float reads back to the same float; str() of a row is what csv writes.
    d = m.diagnostics
    diag = ["", "", "", "", "", "", ""] if d is None else [*map(repr, d[:6]), d.law]
    return [repr(m.t), str(m.vessel), *map(repr, m.pose), *map(repr, m.nu), *diag]


def write_trajectory(path: Path, rows: Iterable[StateMessage]) -> None:
    ordered = sorted(rows, key=lambda m: (m.step, m.vessel))
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows(trajectory_row(m) for m in ordered)


def read_trajectory(path: Path, dt: float) -> list[StateMessage]:
    """Rows of trajectory.csv as messages (derivatives not recorded: zero)."""
    out = []
    zero = (0.0, 0.0, 0.0)
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            t = float(r["t"])
            diag = None
            if r["tau1"]:
                tau1, tau2, z1, z2, z3, s = (float(r[k]) for k in COLUMNS[8:14])
                diag = Diagnostics(tau1, tau2, z1, z2, z3, s, r["law"])
            out.append(
                StateMessage(
                    int(r["vessel"]),
                    round(t / dt),
                    t,
                    0.0,
                    (float(r["x"]), float(r["y"]), float(r["theta"])),
                    (float(r["vx"]), float(r["vy"]), float(r["omega"])),
                    zero,
                    zero,
                    zero,
                    diag,
                )
            )
    return out


def run_metrics(scenario: Scenario, rows: Iterable[StateMessage]) -> FleetMetrics:
    return fleet_metrics(
        scenario.formation, rows, scenario.metrics.tolerance_m, scenario.metrics.final_window_s
    )


def metrics_document(
    scenario: Scenario,
    mode: str,
    m: FleetMetrics,
    wall_time_s: float,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "scenario": scenario.name,
        "mode": mode,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "steps": scenario.steps,
        "tolerance_m": scenario.metrics.tolerance_m,
        "settle_time_s": m.settle_time_s,
        "final_error_m": _finite(m.final_error_m),
        "max_error_m": _finite(m.max_error_m),
        "converged": m.converged,
        "wall_time_s": wall_time_s,
        "real_time_factor": scenario.duration / wall_time_s if wall_time_s > 0 else None,
        "edges": {
            name: {
                "settle_time_s": e.settle_time_s,
                "final_error_m": _finite(e.final_error_m),
                "max_error_m": _finite(e.max_error_m),
            }
            for name, e in m.edges.items()
        },
    }
    doc.update(extra or {})
    return doc


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def write_metrics(path: Path, doc: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(doc, indent=2) + "\n")


def _fmt(x: float | None, unit: str, scale: float = 1.0, digits: int = 3) -> str:
    return "never" if x is None else f"{x * scale:.{digits}f} {unit}"


def summary_table(doc: Mapping[str, Any]) -> str:
    lines = [
        f"{doc['scenario']} ({doc['mode']}): {doc['steps']} steps of {doc['dt']} s, "
        f"wall {doc['wall_time_s']:.2f} s",
        f"{'edge':>8}  {'settle':>10}  {'final':>11}  {'max':>9}",
    ]
    for name, e in doc["edges"].items():
        lines.append(
            f"{name:>8}  {_fmt(e['settle_time_s'], 's', digits=2):>10}  "
            f"{_fmt(e['final_error_m'], 'mm', 1000.0):>11}  {_fmt(e['max_error_m'], 'm'):>9}"
        )
    verdict = "converged" if doc["converged"] else "NOT converged"
    lines.append(
        f"{'fleet':>8}  {_fmt(doc['settle_time_s'], 's', digits=2):>10}  "
        f"{_fmt(doc['final_error_m'], 'mm', 1000.0):>11}  {_fmt(doc['max_error_m'], 'm'):>9}"
        f"  {verdict} (tolerance {doc['tolerance_m']} m)"
    )
    return "\n".join(lines)
