"""Nothing lost, nothing mixed: an earlier run's directory is replaced only with --force (and
then only Flotilla's files), results appear whole or not at all, and a merge leaves a
vessel's bad rows out instead of crashing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flotilla.common.simulation.fleet import simulate_steps
from flotilla.common.wire.messages import StateMessage, decode, encode
from flotilla.launch.inputs.scenario_file import load_scenario
from flotilla.launch.results.files import read_record, run_metrics, simulated_track
from tests.cli_helpers import ROOT, flotilla, variant


def _one_line_refusal(r: subprocess.CompletedProcess[str], out: Path) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(out) in lines[0] and "--force" in lines[0]


def test_simulate_refuses_an_earlier_run_then_force_replaces_only_its_files(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    assert flotilla("simulate", "paper", "--out", str(out)).returncode == 0
    before = (out / "metrics.json").read_bytes()
    # a user's own files, and an earlier `flotilla run`'s leftovers that must not stay
    (out / "notes.txt").write_text("mine")
    (out / "vessels").mkdir()
    (out / "vessels" / "other.txt").write_text("mine too")
    (out / "vessels" / "1.msgs").write_bytes(b"an old vessel log")
    (out / "observer.json").write_text("{}")

    r = flotilla("simulate", "paper", "--out", str(out))
    _one_line_refusal(r, out)
    assert (out / "metrics.json").read_bytes() == before
    assert (out / "vessels" / "1.msgs").exists()

    r = flotilla("simulate", "paper", "--out", str(out), "--force")
    assert r.returncode == 0, r.stderr
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "vessels" / "other.txt").read_text() == "mine too"
    assert not (out / "vessels" / "1.msgs").exists()
    assert not (out / "observer.json").exists()
    assert json.loads((out / "metrics.json").read_text())["converged"] is True
    assert not list(out.glob("*.partial"))


def test_an_out_that_is_a_file_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "results"
    f.write_text("not a directory")
    r = flotilla("simulate", "paper", "--out", str(f))
    assert r.returncode == 2
    assert r.stderr.strip() == f"flotilla simulate: error: --out {f}: exists and is not a directory"


def test_monte_carlo_and_sweep_refuse_their_own_earlier_results(tmp_path: Path) -> None:
    out = tmp_path / "mc"
    args = ("simulate", "paper", "--out", str(out), "--monte-carlo", "1", "--jobs", "1")
    assert flotilla(*args).returncode == 0
    _one_line_refusal(flotilla(*args), out)
    assert flotilla(*args, "--force").returncode == 0
    out = tmp_path / "sweep"
    args = ("sweep", "paper", "--delay", "0", "--jobs", "1", "--out", str(out))
    assert flotilla(*args).returncode == 0
    _one_line_refusal(flotilla(*args), out)
    assert flotilla(*args, "--force").returncode == 0


def test_run_refuses_before_starting_a_process_and_force_keeps_foreign_files(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    assert flotilla("simulate", "paper", "--out", str(out)).returncode == 0
    r = flotilla("run", "paper", "--out", str(out), "--quiet")
    _one_line_refusal(r, out)
    assert not (out / "vessels").exists()  # no vessel was started: none wrote its stderr
    assert not (out / "processes.json").exists()

    (out / "notes.txt").write_text("mine")
    (out / "vessels").mkdir()
    (out / "vessels" / "other.txt").write_text("mine too")
    # an earlier run's log of vessel 1: kept, the new run's vessel would append to it
    (out / "vessels" / "1.msgs").write_bytes(b"\xc1 an old log")
    r = flotilla("run", "paper", "--out", str(out), "--quiet", "--force", timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["converged"] and doc["complete"] and doc["bad_rows"] == {}
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "vessels" / "other.txt").read_text() == "mine too"
    assert "bad rows" not in r.stderr


def test_a_killed_simulate_never_leaves_a_directory_that_looks_complete(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    assert flotilla("simulate", "paper", "--out", str(out)).returncode == 0  # the old run
    long = variant(tmp_path, "paper", duration=900.0)  # long enough to be caught writing
    proc = subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch",
         "simulate", str(long), "--out", str(out), "--force"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    partial = out / "trajectory.csv.partial"
    try:
        deadline = time.monotonic() + 120.0
        while not (partial.exists() and partial.stat().st_size > 1_000_000):
            assert proc.poll() is None, "simulate ended before it could be killed"
            assert time.monotonic() < deadline, "simulate wrote nothing"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    # neither the old run's results nor a new, cut trajectory.csv under the final names
    assert not (out / "metrics.json").exists()
    assert not (out / "trajectory.csv").exists()
    assert not (out / "recording.rrd").exists()
    assert partial.exists()
    assert flotilla("plot", str(out)).returncode == 2  # not a run directory
    # the killed run's leftovers are Flotilla's: refused without --force, removed with it
    _one_line_refusal(flotilla("simulate", "paper", "--out", str(out)), out)
    assert flotilla("simulate", "paper", "--out", str(out), "--force").returncode == 0
    assert not list(out.glob("*.partial"))


# --- merge and bad rows -----------------------------------------------------------------------


def _write_logs(out: Path, logs: dict[int, list[bytes]]) -> None:
    (out / "vessels").mkdir(parents=True, exist_ok=True)
    for v, items in logs.items():
        (out / "vessels" / f"{v}.msgs").write_bytes(b"".join(items))


def _packed(x: object) -> bytes:
    return msgpack.packb(x, use_bin_type=True)


def _good_logs() -> dict[int, list[bytes]]:
    """The paper's fleet's logs as its vessels would have written them (from `simulate`)."""
    logs: dict[int, list[bytes]] = {}
    for step in simulate_steps(load_scenario("paper")):
        for v, m in step.items():
            logs.setdefault(v, []).append(_packed(encode(m)))
    return logs


def _msg(v: int, step: int) -> StateMessage:
    """Vessel v's message of a step of the paper's fleet."""
    for k, messages in enumerate(simulate_steps(load_scenario("paper"))):
        if k == step:
            return messages[v]
    raise ValueError(step)


def test_merge_leaves_bad_rows_out_counts_them_and_writes_what_is_good(
    tmp_path: Path,
) -> None:
    out = tmp_path / "hand"
    logs = _good_logs()
    good = _msg(2, 100)
    # each bad row is a second message of a step the log already holds: kept, it would
    # replace the good one; left out, the run is the reference
    logs[2] += [
        _packed(encode(good._replace(pose=(1e308, 0.0, 0.0)))),  # finite but absurd
        _packed(encode(good._replace(pose=(float("nan"), 0.0, 0.0)))),  # refused by decode
        _packed(encode(good._replace(step=2**63 - 1))),  # would be a step 2^63
        _packed(encode(good._replace(t=99.0))),  # not its step's time
        _packed(encode(good._replace(vessel=3))),  # another vessel's row in 2's log
        _packed(42),  # msgpack, not a message
        _packed(b"\x93garbage"),  # bytes, not a message
    ]
    logs[3].append(_packed(encode(_msg(3, 7)))[:20])  # cut short mid-record
    _write_logs(out, logs)
    (out / "vessels" / "1.json").write_text('{"clock": "realtime", "deadline_misses": "x"}')

    r = flotilla("merge", "paper", str(out))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("merge: vessel")]
    assert lines == [
        "merge: vessel 1: left out 1 bad rows (1 figures file unusable)",
        "merge: vessel 2: left out 7 bad rows (1 a value beyond 1e+06, 1 step outside the run, "
        "1 time not its step's, 1 another vessel's id, 3 not a message)",
        "merge: vessel 3: left out 1 bad rows (1 cut short)",
    ]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["bad_rows"]["2"]["total"] == 7
    assert doc["bad_rows"]["2"]["not a message"] == 3
    assert doc["bad_rows"]["3"] == {"total": 1, "cut short": 1}
    assert set(doc["bad_rows"]) == {"1", "2", "3"}
    # what is good is the whole run: the metrics are the reference's
    sc = load_scenario("paper")
    ref = run_metrics(sc, simulated_track(sc))
    assert doc["complete"] and doc["converged"]
    assert doc["final_error_m"] == ref.final_error_m
    assert doc["max_error_m"] == ref.max_error_m
    assert doc["settle_time_s"] == ref.settle_time_s
    record = read_record(out / "trajectory.csv", sc.dt, sc.formation.vessels)
    assert record.present.sum() == (sc.steps + 1) * len(sc.formation.vessels)


def test_merge_keeps_a_log_up_to_unreadable_bytes_and_says_the_run_is_incomplete(
    tmp_path: Path,
) -> None:
    out = tmp_path / "hand"
    logs = _good_logs()
    logs[4].insert(1000, b"\xc1")  # a byte msgpack never writes: the rest cannot be read
    _write_logs(out, logs)
    r = flotilla("merge", "paper", str(out))
    assert r.returncode == 1, r.stderr  # not converged: vessel 4's last steps are missing
    assert "merge: vessel 4: left out 1 bad rows (1 unreadable bytes)" in r.stderr
    assert "incomplete" in r.stdout
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["rows_per_vessel"]["4"] == 1000
    assert doc["rows_per_vessel"]["1"] == load_scenario("paper").steps + 1
    assert not doc["complete"] and not doc["converged"]
    assert doc["bad_rows"] == {"4": {"total": 1, "unreadable bytes": 1}}


def test_merge_refuses_to_replace_its_results_without_force(tmp_path: Path) -> None:
    out = tmp_path / "hand"
    _write_logs(out, _good_logs())
    assert flotilla("merge", "paper", str(out)).returncode == 0
    (out / "notes.txt").write_text("mine")
    before = (out / "metrics.json").read_bytes()
    r = flotilla("merge", "paper", str(out))
    _one_line_refusal(r, out)
    assert (out / "metrics.json").read_bytes() == before
    r = flotilla("merge", "paper", str(out), "--force")
    assert r.returncode == 0, r.stderr
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "vessels" / "4.msgs").exists()  # what is merged is never removed


@pytest.mark.parametrize("text", ["", "not json", "[1, 2]", '{"clock": 3}'])
def test_a_vessels_unusable_figures_are_left_out(tmp_path: Path, text: str) -> None:
    out = tmp_path / "hand"
    _write_logs(out, _good_logs())
    (out / "vessels" / "2.json").write_text(text)
    r = flotilla("merge", "paper", str(out))
    assert r.returncode == 0, r.stderr
    assert "merge: vessel 2: left out 1 bad rows (1 figures file unusable)" in r.stderr


def test_a_vessel_started_by_hand_does_not_append_to_an_earlier_runs_log(
    tmp_path: Path,
) -> None:
    from flotilla.launch.errors import UsageError
    from flotilla.launch.results.run_dir import claim_vessel_log

    vessels = tmp_path / "vessels"
    vessels.mkdir()
    old = b"".join(_good_logs()[1][:10])
    (vessels / "1.msgs").write_bytes(old)
    r = flotilla("vessel", "paper", "--id", "1", "--out", str(tmp_path))
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (
        f"flotilla vessel: error: {vessels}: holds an earlier run's log of vessel 1; pass "
        "--force to replace it, --resume to carry on from it, or choose another --out"
    )
    assert (vessels / "1.msgs").read_bytes() == old
    # --force removes that vessel's files only
    (vessels / "1.json").write_text("{}")
    (vessels / "2.msgs").write_bytes(old)
    (vessels / "1.txt").write_text("mine")
    claim_vessel_log(tmp_path, 1, force=True)
    assert sorted(p.name for p in vessels.iterdir()) == ["1.txt", "2.msgs"]
    with pytest.raises(UsageError):
        claim_vessel_log(tmp_path, 2, force=False)


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_a_killed_run_leaves_no_results_that_look_complete(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert flotilla("simulate", "paper", "--out", str(out)).returncode == 0  # the old run
    long = variant(tmp_path, "paper", duration=600.0)
    launcher = subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch", "run", str(long), "--out", str(out), "--force",
         "--quiet", "--no-recording"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    pids: list[int] = []
    try:
        log = out / "vessels" / "4.msgs"
        deadline = time.monotonic() + 120.0
        while not (log.exists() and log.stat().st_size > 0):
            assert launcher.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no vessel logged a step"
            time.sleep(0.05)
        pids = list(json.loads((out / "processes.json").read_text()).values())
        os.kill(launcher.pid, signal.SIGKILL)
        launcher.wait()
        # the vessels leave on their own once their parent is gone
        deadline = time.monotonic() + 60.0
        while any(_alive(p) for p in pids if p != launcher.pid):
            assert time.monotonic() < deadline, "vessels outlived the launcher"
            time.sleep(0.1)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        for p in pids:
            if p != launcher.pid and _alive(p):
                os.kill(p, signal.SIGKILL)
    assert not (out / "metrics.json").exists()
    assert not (out / "trajectory.csv").exists()
    assert not (out / "recording.rrd").exists()  # the old run's: removed at the start
    assert (out / "vessels" / "4.msgs").stat().st_size > 0  # what the vessels did is kept


# --- merge never crashes: property-based -------------------------------------------------------

_floats_any = st.floats(allow_nan=True, allow_infinity=True)
_ints_packable = st.integers(min_value=-(2**63), max_value=2**64 - 1)


@st.composite
def _bad_record(draw: st.DrawFn, good: StateMessage) -> bytes:
    """A record a vessel's log might hold after a crash, an edit or an attack."""
    kind = draw(st.sampled_from(["fields", "bytes", "item"]))
    if kind == "bytes":
        return draw(st.binary(max_size=40))
    if kind == "item":
        item = draw(st.one_of(_ints_packable, _floats_any, st.text(max_size=10),
                              st.lists(_floats_any, max_size=12)))
        return _packed(item)
    vec = st.tuples(_floats_any, _floats_any, _floats_any)
    m = good._replace(
        vessel=draw(st.one_of(st.just(good.vessel), st.integers(0, 2**32))),
        step=draw(st.one_of(st.just(good.step), st.integers(0, 2**63 - 1))),
        t=draw(st.one_of(st.just(good.t), _floats_any)),
        sent_wall=draw(st.one_of(st.just(good.sent_wall), _floats_any)),
        pose=draw(st.one_of(st.just(good.pose), vec)),
        nu=draw(st.one_of(st.just(good.nu), vec)),
    )
    return _packed(encode(m))


_SHORT: dict[str, object] = {}


def _short_logs(tmp: Path) -> tuple[Path, dict[int, list[bytes]]]:
    """A 2-s variant of the paper's scenario and its fleet's logs (made once)."""
    if not _SHORT:
        path = variant(tmp, "paper", duration=2.0)
        logs: dict[int, list[bytes]] = {}
        for step in simulate_steps(load_scenario(str(path), check_reference=False)):
            for v, m in step.items():
                logs.setdefault(v, []).append(_packed(encode(m)))
        _SHORT.update(path=path, logs=logs)
    return _SHORT["path"], _SHORT["logs"]  # type: ignore[return-value]


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_merge_never_crashes_on_any_bad_records(tmp_path_factory: pytest.TempPathFactory,
                                                data: st.DataObject) -> None:
    from flotilla.launch.results.bad_rows import ABSURD
    from flotilla.launch.results.merge import merge_run

    path, good = _short_logs(tmp_path_factory.mktemp("scenario"))
    sc = load_scenario(str(path), check_reference=False)
    out = tmp_path_factory.mktemp("merge")
    logs = {v: list(items) for v, items in good.items()}
    for _ in range(data.draw(st.integers(1, 5))):
        v = data.draw(st.sampled_from(sorted(logs)))
        at = data.draw(st.integers(0, len(logs[v])))
        some = good[v][min(at, len(good[v]) - 1)]
        logs[v].insert(at, data.draw(_bad_record(decode(msgpack.unpackb(some)))))
    _write_logs(out, logs)
    doc = merge_run(sc, out, None, {})  # never raises
    if doc is None:
        return
    text = (out / "metrics.json").read_text()

    def no_constant(name: str) -> None:
        raise AssertionError(f"metrics.json holds {name}")

    json.loads(text, parse_constant=no_constant)  # strict JSON: no NaN, no Infinity
    record = read_record(out / "trajectory.csv", sc.dt, sc.formation.vessels)
    pose = record.track.pose[record.track.present]
    assert np.all(np.isfinite(pose)) and np.all(np.abs(pose) <= ABSURD)
    assert record.present.sum() <= (sc.steps + 1) * len(sc.formation.vessels)


def test_a_merge_removes_an_export_of_the_results_it_replaces(tmp_path: Path) -> None:
    from flotilla.launch.errors import UsageError
    from flotilla.launch.results.run_dir import MERGE_FILES, RUN_MCAP, claim

    (tmp_path / RUN_MCAP).write_bytes(b"an export of an earlier merge")
    with pytest.raises(UsageError, match=r"run\.mcap"):
        claim(tmp_path, MERGE_FILES, force=False)
    claim(tmp_path, MERGE_FILES, force=True)
    assert not (tmp_path / RUN_MCAP).exists()


def test_a_merge_reports_the_filter_and_fails_on_a_violation_when_asked(tmp_path: Path) -> None:
    """The vessels' logs of crossing, merged: the summary and metrics.json say what the
    safety filter did, as simulate's do; without the filter the pass is too close, and
    --fail-on-violation makes that exit 4, every result written."""
    from tests.conftest import scenario_data

    safety = scenario_data("crossing")["safety"]
    for name, filtered in (("on", True), ("off", False)):
        path = variant(tmp_path, "crossing", safety={**safety, "filter": filtered})
        sc = load_scenario(str(path))
        out = tmp_path / name
        logs: dict[int, list[bytes]] = {}
        for step in simulate_steps(sc, "scalar"):  # the compiled engine has no filter yet
            for v, m in step.items():
                logs.setdefault(v, []).append(_packed(encode(m)))
        _write_logs(out, logs)
        ref = tmp_path / f"{name}-simulated"
        assert flotilla("simulate", str(path), "--engine", "scalar", "--out",
                        str(ref)).returncode == 0
        r = flotilla("merge", str(path), str(out), "--fail-on-violation")
        doc = json.loads((out / "metrics.json").read_text())
        simulated = json.loads((ref / "metrics.json").read_text())
        assert doc["safety_filter"] == simulated["safety_filter"]
        assert doc["safety_filter"]["on"] is filtered
        assert r.returncode == (0 if filtered else 4), r.stderr
        assert ("safety filter: off" in r.stdout) is not filtered
        assert (doc["closest_approach"]["violation_count"] > 0) is not filtered
        assert (out / "trajectory.csv").is_file() and (out / "recording.rrd").is_file()


def _run_fails_on_violation() -> bool:
    """Whether `flotilla run` takes --fail-on-violation (launch/fleet/run_cmd.py adds it with
    launch.inputs.flags.add_fail_on_violation_argument)."""
    from flotilla.launch.cli import build_parser

    args, _ = build_parser("run").parse_known_args(["run", "paper", "--fail-on-violation"])
    return hasattr(args, "fail_on_violation")


@pytest.mark.skipif(not _run_fails_on_violation(),
                    reason="flotilla run has no --fail-on-violation yet (launch/fleet/run_cmd.py)")
def test_run_fails_on_a_violation_when_asked(tmp_path: Path) -> None:
    from tests.conftest import scenario_data

    safety = {**scenario_data("crossing")["safety"], "filter": False}
    path = variant(tmp_path, "crossing", safety=safety, duration=6.0)
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--out", str(out), "--viewer", "none", "--quiet",
                 "--fail-on-violation", timeout=300)
    assert r.returncode == 4, r.stdout + r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["closest_approach"]["violations"] == ["1-2"]
    assert doc["safety_filter"]["on"] is False
    assert (out / "trajectory.csv").is_file() and (out / "recording.rrd").is_file()


def test_a_merge_leaves_out_a_filter_status_or_contact_the_run_cannot_have() -> None:
    from flotilla.common.safety.filter import NO_CONTACT
    from flotilla.launch.results.bad_rows import FILTER_FIELDS, screen

    sc = load_scenario("paper")  # vessels 0-4, no obstacle
    good = _msg(2, 100)
    assert good.diagnostics is not None

    def filtered(status: float, contact: float) -> StateMessage:
        assert good.diagnostics is not None
        d = good.diagnostics._replace(safety_status=status, safety_contact=contact)
        return good._replace(diagnostics=d)

    fine = [filtered(0.0, NO_CONTACT), filtered(1.0, 0.0), filtered(2.0, 4.0)]
    bad = [filtered(1.0, 5.0), filtered(1.0, -1.0), filtered(3.0, 1.0), filtered(1.0, 1.5),
           filtered(0.5, 1.0)]
    kept, why = screen(sc, 2, fine + bad)
    assert kept == fine and why == {FILTER_FIELDS: len(bad)}
