"""Real network faults on a fleet across hosts: the table of docs/real-links.md.

The paper's fleet, one vessel per network namespace (tests/netlab.py), each host's launcher in
its namespace, Zenoh over mutual TLS between their addresses (tests/fleet_lab.py, the same
harness as tests/test_hosts.py), realtime, under each case of tests/fleet_lab.CASES: packet loss
(nftables), a fixed delay (NFQUEUE at real-time priority) against the in-process delay of the
same size, a cut cable shorter and longer than Zenoh's session lease, a thin link (tbf) and a
partition; and hosts whose clocks disagree (libfaketime: 5, 50, 500 ms, a drift, 1 s), with
--clocks the columns of what the vessels measured of them. With --router-attacks, instead, the
fleet in router mode, quiet and under the attacks of tests/lab_attacks.py (a host with vessel
3's stolen files), and where each attack was counted. Prints one row per run; asserts nothing.
Needs root (network namespaces).

    .venv/bin/python benchmarks/bench_netfaults.py                    # every case, ~12 min
    .venv/bin/python benchmarks/bench_netfaults.py --case "no fault" --repeat 3
    .venv/bin/python benchmarks/bench_netfaults.py --clocks                  # the clock rows
    .venv/bin/python benchmarks/bench_netfaults.py --router-attacks --repeat 2  # router mode
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fleet_lab import CASES, CLOCK_CASES, Outcome, host_name, run_case  # noqa: E402
from tests.netlab import Lab, unavailable_reason  # noqa: E402

COLUMNS = ("case", "transport", "settle_s", "final_mm", "converged", "link", "age_p50_ms",
           "age_p99_ms", "age_max_ms", "recovered_s")
# the clock rows' own columns (tests/fleet_lab.clock_row): with --clocks, after those
CLOCK_COLUMNS = ("clock_ms", "residual_ms", "clock_warnings", "future_or_clock")


def _cell(v: object) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", action="append", choices=sorted(CASES), default=None,
                    help="a case of tests/fleet_lab.CASES (repeatable; default all)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case")
    ap.add_argument("--link", choices=("quic", "tcp"), default=None,
                    help="run every case on this link kind (default: each case's own)")
    ap.add_argument("--json", type=Path, default=None, help="also write every row here")
    ap.add_argument("--clocks", action="store_true",
                    help="the clock cases (default: only those given with --case, or all "
                    "cases), with their columns")
    ap.add_argument("--heat-map", type=Path, default=None, metavar="PNG",
                    help="instead: every host's air rate x loss at host 1 (THIN_RATES x "
                    "THIN_LOSSES), a row each, and the grid drawn to PNG")
    ap.add_argument("--router-attacks", action="store_true",
                    help="instead: the fleet in router mode, quiet and under every attack of "
                    "tests/lab_attacks.py at once, each --repeat times (their own columns)")
    a = ap.parse_args()
    reason = unavailable_reason()
    if reason is not None:
        print(f"bench_netfaults: cannot build the lab: {reason}", file=sys.stderr)
        return 2
    if a.router_attacks:
        return router_attacks(a.repeat, a.json)
    if a.heat_map is not None:
        return heat_map(a.heat_map, a.json)
    clocks = [c.name for c in CLOCK_CASES]
    names = a.case or (clocks if a.clocks else list(CASES))
    columns = COLUMNS + (CLOCK_COLUMNS if a.clocks else ())
    print("| " + " | ".join(columns) + " |")
    print("|" + " --- |" * len(columns))
    rows = []
    for name in names:
        for _ in range(a.repeat):
            with Lab([host_name(v) for v in range(5)]) as lab, \
                    tempfile.TemporaryDirectory() as tmp:
                try:
                    case = CASES[name]
                    if a.link is not None:
                        case = dataclasses.replace(case, link=a.link)
                    o: Outcome = run_case(lab, Path(tmp), case)
                except RuntimeError as exc:  # a run that failed is a row too
                    print(f"| {name} | failed: {str(exc).splitlines()[0]} |", flush=True)
                    continue
            row = o.row()
            rows.append(row)
            print("| " + " | ".join(_cell(row[c]) for c in columns) + " |", flush=True)
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


THIN_RATES = (32.0, 64.0, 160.0, 320.0, 640.0)  # kbit/s out of every host
THIN_LOSSES = (0.0, 10.0, 30.0)  # % both ways at host 1


def heat_map(picture: Path, json_out: Path | None) -> int:
    """The fleet on every rate x loss of the grid (tests/fleet_lab.thin_case), a row each; then
    the final error of each, converged or not, drawn as a grid."""
    from tests.fleet_lab import thin_case

    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + " --- |" * len(COLUMNS))
    grid: dict[tuple[float, float], dict[str, object] | None] = {}
    for kbit in THIN_RATES:
        for percent in THIN_LOSSES:
            case = thin_case(kbit, percent)
            with Lab([host_name(v) for v in range(5)]) as lab, \
                    tempfile.TemporaryDirectory() as tmp:
                try:
                    row: dict[str, object] | None = run_case(lab, Path(tmp), case).row()
                except RuntimeError as exc:
                    print(f"| {case.name} | failed: {str(exc).splitlines()[0]} |", flush=True)
                    row = None
            grid[kbit, percent] = row
            if row is not None:
                print("| " + " | ".join(_cell(row[c]) for c in COLUMNS) + " |", flush=True)
    if json_out is not None:
        json_out.write_text(json.dumps([r for r in grid.values() if r], indent=1) + "\n")
    _draw_heat_map(grid, picture)
    print(f"wrote {picture}")
    return 0


def _draw_heat_map(grid: dict[tuple[float, float], dict[str, object] | None],
                   picture: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    final = np.full((len(THIN_LOSSES), len(THIN_RATES)), np.nan)
    for (kbit, percent), row in grid.items():
        if row is not None:
            final[THIN_LOSSES.index(percent), THIN_RATES.index(kbit)] = row["final_mm"]
    fig, ax = plt.subplots(figsize=(7.0, 3.6), dpi=120)
    shown = np.clip(final, 0.1, 1e4)
    im = ax.imshow(shown, cmap="viridis_r", norm=LogNorm(0.1, 1e4), origin="lower",
                   aspect="auto")
    for (kbit, percent), row in grid.items():
        i, j = THIN_LOSSES.index(percent), THIN_RATES.index(kbit)
        if row is None:
            text = "failed"
        else:
            mm = float(row["final_mm"])  # type: ignore[arg-type]
            text = (f"{mm:.1f} mm" if mm < 100 else f"{mm / 1000:.2f} m") + (
                "" if row["converged"] else "\nnot converged")
        ax.text(j, i, text, ha="center", va="center", fontsize=8,
                color="white" if np.nan_to_num(shown[i, j]) > 30 else "black")
    ax.set_xticks(range(len(THIN_RATES)), [f"{k:g}" for k in THIN_RATES])
    ax.set_yticks(range(len(THIN_LOSSES)), [f"{p:g} %" for p in THIN_LOSSES])
    ax.set_xlabel("air rate out of every host (kbit/s, tbf)")
    ax.set_ylabel("loss both ways at host 1")
    ax.set_title("The paper's fleet over QUIC, realtime, secure: final error", fontsize=10)
    fig.colorbar(im, ax=ax, label="final error (mm)")
    fig.tight_layout()
    fig.savefig(picture)
    plt.close(fig)


ATTACK_COLUMNS = ("case", "settle_s", "final_mm", "converged", "edges_mm", "rejected_4<-3",
                  "bad_0-3", "rate_cuts", "misses", "attacker")
ROUTER_S = 20.0


def router_attacks(repeat: int, json_out: Path | None) -> int:
    """The rows of the router-mode attack runs (tests/lab_attacks.py; tests/test_hosts.py
    asserts them): quiet and attacked in turn, so that the machine's load falls on both."""
    from tests.lab_attacks import rate_cuts, run_router

    print("| " + " | ".join(ATTACK_COLUMNS) + " |")
    print("|" + " --- |" * len(ATTACK_COLUMNS))
    rows = []
    for _ in range(repeat):
        for attacked in (False, True):
            name = "router mode, " + ("attacked" if attacked else "quiet")
            with Lab([host_name(v) for v in range(5)]) as lab, \
                    tempfile.TemporaryDirectory() as tmp:
                try:
                    run = run_router(lab, Path(tmp), ROUTER_S, attacked)
                except RuntimeError as exc:
                    print(f"| {name} | failed: {str(exc).splitlines()[0]} |", flush=True)
                    continue
            m, att = run.metrics, run.attack
            row = {
                "case": name,
                "settle_s": m["settle_time_s"],
                "final_mm": round(m["final_error_m"] * 1000, 1),
                "converged": m["converged"],
                "edges_mm": ", ".join(f"{k} {e['final_error_m'] * 1000:.1f}"
                                      for k, e in m["edges"].items()),
                "rejected_4<-3": run.rejected("4<-3"),
                "bad_0-3": sum(run.stats[v]["bad_messages"] for v in range(4)),
                # how often each vessel cut its send rate (common.link.send_rate)
                "rate_cuts": {v: n for v, s in run.stats.items() if (n := rate_cuts(s))},
                "misses": sum(s["deadline_misses"] for s in run.stats.values()),
                "attacker": None if att is None else
                f"sent {att['sent']}; matching {att['matching']}; refused {sorted(att['refused'])}",
            }
            rows.append(row)
            print("| " + " | ".join(_cell(row[c]) for c in ATTACK_COLUMNS) + " |", flush=True)
    if json_out is not None:
        json_out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
