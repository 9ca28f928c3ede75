"""Real network faults on a fleet across hosts: the table of docs/real-links.md.

The paper's fleet, one vessel per network namespace (tests/netlab.py), each host's launcher in
its namespace, Zenoh over mutual TLS between their addresses (tests/fleet_lab.py, the same
harness as tests/test_hosts.py), realtime, under each case of tests/fleet_lab.CASES: packet loss
(nftables), a fixed delay (NFQUEUE at real-time priority) against the in-process delay of the
same size, a cut cable shorter and longer than Zenoh's session lease, a thin link (tbf) and a
partition. Prints one row per run; asserts nothing. Needs root (network namespaces).

    .venv/bin/python benchmarks/bench_netfaults.py                    # every case, ~12 min
    .venv/bin/python benchmarks/bench_netfaults.py --case "no fault" --repeat 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fleet_lab import CASES, Outcome, host_name, run_case  # noqa: E402
from tests.netlab import Lab, unavailable_reason  # noqa: E402

COLUMNS = ("case", "transport", "settle_s", "final_mm", "converged", "link", "age_p50_ms",
           "age_p99_ms", "age_max_ms", "recovered_s")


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
    a = ap.parse_args()
    reason = unavailable_reason()
    if reason is not None:
        print(f"bench_netfaults: cannot build the lab: {reason}", file=sys.stderr)
        return 2
    names = a.case or list(CASES)
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + " --- |" * len(COLUMNS))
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
            print("| " + " | ".join(_cell(row[c]) for c in COLUMNS) + " |", flush=True)
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
