"""The Rerun recording: what is in it, read back with Rerun's own reader."""

from __future__ import annotations

import itertools
import json
import math
import random
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections import Counter, defaultdict
from pathlib import Path

import pytest

from flotilla.agents.vessel_log import read_log
from flotilla.common.safety.filter import NO_CONTACT
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.wire.messages import StateMessage, encode, encode_batch
from flotilla.observer.rerun_log import MISSES_EVERY, SHAPE_EVERY, TRAIL_EVERY
from tests.cli_helpers import ROOT, flotilla, variant
from tests.conftest import scenario_data
from tests.rrd_helpers import chunks, static_entities, temporal_rows, temporal_values, verify


def expected_entities(sc: Scenario) -> set[str]:
    names = {f"/map/vessels/{v}" for v in sc.formation.vessels}
    names |= {f"/errors/position/{e.follower}_from_{e.neighbour}" for e in sc.formation.edges}
    names |= {f"/errors/heading/{e.follower}_from_{e.neighbour}" for e in sc.formation.edges}
    for v in sc.formation.followers:
        names |= {f"/vessels/{v}/{k}" for k in ("z", "s", "tau", "law", "crab")}
        names.add(f"/sea/estimate/{v}")
    return names


def expected_rows(sc: Scenario, sent: list[StateMessage]) -> Counter[str]:
    """The rows per entity a recording of these messages holds, worked out message by message
    from the rules in observer/rerun_log.py's docstring."""
    rows: Counter[str] = Counter()
    by_vessel: dict[int, list[StateMessage]] = defaultdict(list)
    for m in sorted(sent, key=lambda m: (m.vessel, m.step)):
        by_vessel[m.vessel].append(m)
    at: dict[int, dict[int, StateMessage]] = defaultdict(dict)
    for v, ms in by_vessel.items():
        rows[f"/map/vessels/{v}"] += len(ms)
        points = [m for i, m in enumerate(ms) if i == 0 or m.step % TRAIL_EVERY == 0]
        rows[f"/map/trails/{v}"] += len(points) - 1  # a row per segment between two points
        misses, hz = -1, math.nan
        for m in ms:
            at[m.step][v] = m
            if m.diagnostics is not None:
                for k in ("z", "s", "tau", "law", "crab"):
                    rows[f"/vessels/{v}/{k}"] += 1
                rows[f"/sea/estimate/{v}"] += 1
                if sc.safety.filter.on:
                    rows[f"/vessels/{v}/safety"] += 1
            if m.runtime is not None:
                if m.step % MISSES_EVERY == 0 or m.runtime.deadline_misses != misses:
                    rows[f"/vessels/{v}/deadline_misses"] += 1
                misses = m.runtime.deadline_misses
                for j, _ in m.runtime.link_ages:
                    rows[f"/links/{v}_from_{j}/age_ms"] += 1
                # the send rate likewise, and with each of its rows what v puts on each link
                # it is the neighbour of
                if m.step % MISSES_EVERY == 0 or m.runtime.send_hz != hz:
                    rows[f"/vessels/{v}/send_hz"] += 1
                    for e in sc.formation.edges:
                        if e.neighbour == v:
                            rows[f"/links/{e.follower}_from_{v}/kbit_s"] += 1
                hz = m.runtime.send_hz
    too_close = False
    drawn = {"active": False, "fallback": False}  # the filter's lines at the last step
    for k, known in sorted(at.items()):
        for e in sc.formation.edges:
            if e.follower in known and e.neighbour in known:
                rows[f"/errors/position/{e.follower}_from_{e.neighbour}"] += 1
                rows[f"/errors/heading/{e.follower}_from_{e.neighbour}"] += 1
        if len(known) == len(sc.formation.vessels) and k % SHAPE_EVERY == 0:
            for shape in ("slots", "formation", "graph"):
                rows[f"/map/{shape}"] += 1
            rows["/sea/current"] += 1  # the true current, and its arrow and the wind's:
            if sc.sea.current.speed_m_s > 0.0:
                rows["/map/current"] += 1
            if sc.sea.wind is not None:
                rows["/map/wind"] += 1
        if len(known) == len(sc.formation.vessels):
            # the closest pair of hulls (the virtual leader is none): its distance, a segment
            # while too close, a clear after
            rows["/proximity/min_distance"] += 1
            hulls = [m for v, m in known.items() if v != 0]
            closest = min(
                math.dist(a.pose[:2], b.pose[:2]) for a, b in itertools.combinations(hulls, 2)
            )
            now = closest < sc.safety.safety_distance_m
            if now or too_close:
                rows["/map/too_close"] += 1
            too_close = now
            if sc.safety.filter.on:
                # the sensing ranges every such step, the contacts every SHAPE_EVERY; a line
                # per follower whose filter is active (fallback apart), cleared after
                rows["/map/sensing"] += 1
                if k % SHAPE_EVERY == 0:
                    rows["/map/contacts"] += 1
                status = [m.diagnostics.safety_status for m in known.values()
                          if m.diagnostics and m.diagnostics.safety_contact != NO_CONTACT]
                for kind, binds in (("active", 1.0 in status), ("fallback", 2.0 in status)):
                    if binds or drawn[kind]:
                        rows[f"/map/constraints/{kind}"] += 1
                    drawn[kind] = binds
    rows["/proximity/safety_distance"] = 2  # the first and the last step
    return rows


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    r = flotilla("simulate", "paper", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_simulate_records_every_vessel_and_every_step(
    simulated: Path, paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    rrd = simulated / "recording.rrd"
    assert verify(rrd).returncode == 0
    rows = temporal_rows(rrd)
    for entity in expected_entities(paper):
        assert rows[entity] == paper.steps + 1, entity
    assert {"/map/reference", "/map/trails/1"} <= static_entities(rrd)
    for entity in ("/map/slots", "/map/formation", "/map/graph"):
        assert rows[entity] == paper.steps // SHAPE_EVERY + 1, entity
    for v in paper.formation.vessels:
        assert rows[f"/map/trails/{v}"] == paper.steps // TRAIL_EVERY
    assert rows == expected_rows(paper, paper_rows)


def test_recorded_values_are_the_runs(
    simulated: Path, paper: Scenario, paper_rows: list[StateMessage]
) -> None:
    rrd = simulated / "recording.rrd"
    last = {m.vessel: m.pose for m in paper_rows if m.step == paper.steps}
    fm = paper.formation
    origins = dict(temporal_values(rrd, "/map/graph", "Arrows2D:origins"))[paper.steps]
    vectors = dict(temporal_values(rrd, "/map/graph", "Arrows2D:vectors"))[paper.steps]
    for e, o, v in zip(fm.edges, origins, vectors, strict=True):
        j, i = last[e.neighbour], last[e.follower]
        assert o == pytest.approx(j[:2], abs=1e-5)
        assert v == pytest.approx((i[0] - j[0], i[1] - j[1]), abs=1e-5)
    slots = dict(temporal_values(rrd, "/map/slots", "Points2D:positions"))[paper.steps]
    lead = last[0]
    assert slots == [pytest.approx((lead[0] + fm.slots[v][0], lead[1] + fm.slots[v][1]), abs=1e-5)
                     for v in fm.followers]
    from flotilla.common.results.metrics import edge_series

    for series in edge_series(fm, paper_rows):
        path = series.name.replace("<-", "_from_")
        got = temporal_values(rrd, f"/errors/position/{path}", "Scalars:scalars")
        assert [v[0] for _, v in got] == pytest.approx(series.position.tolist(), abs=1e-12)
    hull = dict(temporal_values(rrd, "/map/vessels/2", "LineStrips2D:strips"))[paper.steps]
    bow = hull[0][0]  # the first point is the bow: 0.56 of the hull's 0.4 m ahead of the pose
    x, y, th = last[2]
    ahead = 0.56 * paper.followers[2].hull.length_m
    assert bow == pytest.approx((x + ahead * math.cos(th), y + ahead * math.sin(th)), abs=1e-5)
    beam = dict(temporal_values(rrd, "/map/vessels/2", "LineStrips2D:strips"))[paper.steps]
    (bx, by), (px, py) = beam[0][2], beam[0][3]  # the stern's corners: a beam apart
    assert math.hypot(bx - px, by - py) == pytest.approx(paper.followers[2].hull.beam_m, 1e-5)


def test_trails_are_segments_never_relogged(simulated: Path, paper: Scenario) -> None:
    rrd = simulated / "recording.rrd"
    for v in paper.formation.vessels:
        rows = temporal_values(rrd, f"/map/trails/{v}", "LineStrips2D:strips")
        # every row one segment of two points, each beginning where the one before ended,
        # every TRAIL_EVERY steps: the path, each point logged once
        assert [s for s, _ in rows] == list(range(TRAIL_EVERY, paper.steps + 1, TRAIL_EVERY))
        segments = [strips for _, strips in rows]
        assert all(len(strips) == 1 and len(strips[0]) == 2 for strips in segments)
        for a, b in itertools.pairwise(segments):
            assert a[0][1] == b[0][0]


def test_a_recording_grows_linearly_with_the_run(tmp_path: Path, paper: Scenario) -> None:
    sizes = {}
    for seconds in (20, 40, 60):
        out = tmp_path / str(seconds)
        r = flotilla("simulate", str(variant(tmp_path, "paper", duration=float(seconds))),
                     "--out", str(out))
        assert r.returncode in (0, 1), r.stderr
        sizes[seconds] = (out / "recording.rrd").stat().st_size
    # as much per 20 s late in the run as early on: nothing is re-logged
    assert 0.9 < (sizes[60] - sizes[40]) / (sizes[40] - sizes[20]) < 1.1, sizes
    # near 3 times the size for 3 times the run; the rest is what any run holds once (static
    # styles of each entity, the blueprint: some 0.25 MB for the paper's fleet)
    assert 2.5 < sizes[60] / sizes[20] < 3.05, sizes
    vessels = len(paper.formation.vessels)
    assert sizes[60] / (vessels * 1.0) < 2e6  # bytes per vessel-minute, all in
    assert (sizes[60] - sizes[20]) / (vessels * 40 / 60) < 2e6  # ... and as it grows


@pytest.mark.parametrize("name", ["paper", "crossing"])  # crossing: too close at 2.2-2.3 s
def test_the_observer_does_not_care_how_messages_are_batched(tmp_path: Path, name: str) -> None:
    from flotilla.common.scenario.parse import parse_scenario
    from flotilla.observer.process import Ingest
    from flotilla.observer.rerun_log import close_recording, open_recording

    data = scenario_data(name)
    data["duration"] = 3.0
    sc = parse_scenario(data, name)
    sent = simulate(sc)
    rng = random.Random(1)
    by_vessel: dict[int, list[bytes]] = defaultdict(list)
    for m in sent:
        by_vessel[m.vessel].append(encode(m))
    payloads = []
    for v, encoded in by_vessel.items():
        size = {0: 1, 1: 10}.get(v)  # the leader one at a time, vessel 1 by ten, others any
        behind = rng.random() * 8  # each vessel's own stream in order, some behind others
        i = 0
        while i < len(encoded):
            n = size or rng.randint(1, 17)
            payloads.append((i + behind, encode_batch(encoded[i : i + n])))
            i += n
    payloads.sort(key=lambda p: p[0])
    rrd = tmp_path / "recording.rrd"
    logger = open_recording(sc, rrd)
    ingest = Ingest(sc, logger)
    for i, (_, p) in enumerate(payloads):
        ingest.payload(p)
        if i % 7 == 0:
            ingest.log()
    ingest.payload(b"not msgpack at all \xc1")
    ingest.log()
    assert ingest.complete()
    close_recording(logger)
    assert ingest.bad == 1
    assert temporal_rows(rrd) == expected_rows(sc, sent)


def _send_hz(vessel: int, step: int) -> float:
    """A send rate that a vessel's rate controller could have: the step rate, cut and grown
    back at times of the vessel's own."""
    return 100.0 if (step + 13 * vessel) % 70 < 40 else 70.0 - 7 * vessel


def test_send_rates_and_what_each_link_carries_are_recorded(tmp_path: Path) -> None:
    """vessels/<id>/send_hz every MISSES_EVERY steps and where it changes; with each of its rows
    links/<i>_from_<j>/kbit_s on each link out of j: j's rate times its messages' bytes on the
    air. Read back from the file, through the observer's reading of telemetry."""
    from flotilla.common.link.send_rate import on_air_bytes
    from flotilla.common.scenario.parse import parse_scenario
    from flotilla.common.wire.messages import RuntimeInfo
    from flotilla.observer.process import Ingest
    from flotilla.observer.rerun_log import close_recording, open_recording

    data = scenario_data("paper")
    data["duration"] = 2.0
    sc = parse_scenario(data, "paper")
    fm = sc.formation
    sent = [
        m._replace(runtime=RuntimeInfo(
            m.step // 50, tuple((j, 0.01) for j in fm.in_neighbours(m.vessel)),
            _send_hz(m.vessel, m.step),
        ))
        for m in simulate(sc)
    ]
    rrd = tmp_path / "recording.rrd"
    logger = open_recording(sc, rrd)
    ingest = Ingest(sc, logger)
    for v in fm.vessels:
        mine = [encode(m) for m in sent if m.vessel == v]
        for i in range(0, len(mine), 10):  # as realtime vessels send them: ten steps a batch
            ingest.payload(encode_batch(mine[i : i + 10]))
        ingest.log()
    assert ingest.complete()
    close_recording(logger)
    rows = temporal_rows(rrd)
    assert rows == expected_rows(sc, sent)
    for v in fm.vessels:
        logged = [(k, _send_hz(v, k)) for k in range(sc.steps + 1)
                  if k % MISSES_EVERY == 0 or _send_hz(v, k) != _send_hz(v, k - 1)]
        assert len(logged) < sc.steps // 4  # not every step
        got = temporal_values(rrd, f"/vessels/{v}/send_hz", "Scalars:scalars")
        assert got == [(k, [hz]) for k, hz in logged], v
        for e in fm.edges:
            if e.neighbour != v:
                continue
            got = temporal_values(rrd, f"/links/{e.follower}_from_{v}/kbit_s", "Scalars:scalars")
            assert [k for k, _ in got] == [k for k, _ in logged], e.name
            want = [hz * on_air_bytes() * 8 / 1000 for _, hz in logged]
            assert [x for _, (x,) in got] == pytest.approx(want, rel=1e-12), e.name
    # the figures a run with no runtime figures never had: styles only, no rows
    assert {"/vessels/1/send_hz", "/links/1_from_0/kbit_s"} <= static_entities(rrd)


@pytest.mark.serial
def test_realtime_run_records_every_entity(tmp_path: Path, paper: Scenario) -> None:
    path = variant(tmp_path, "paper", duration=8.0)
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--clock", "realtime", "--viewer", "none", "--out", str(out),
                 "--quiet")
    assert r.returncode in (0, 1), r.stderr  # 8 s may be too short to converge
    rrd = out / "recording.rrd"
    # whole, and without Rerun's footer: its index of the chunks grows in memory with the run
    assert verify(rrd, footer=False).returncode == 0
    assert verify(rrd).returncode != 0
    seen = json.loads((out / "observer.json").read_text())["logged"]
    sent = [m for v in paper.formation.vessels for m in read_log(out, v)]
    steps = round(8.0 / paper.dt) + 1
    assert len(sent) == steps * len(paper.formation.vessels)
    rows, expected = temporal_rows(rrd), expected_rows(paper, sent)
    assert {f"/links/{e.follower}_from_{e.neighbour}/{k}" for e in paper.formation.edges
            for k in ("age_ms", "kbit_s")} | {
        f"/vessels/{v}/{k}" for v in paper.formation.vessels
        for k in ("deadline_misses", "send_hz")
    } <= set(expected)
    # every vessel sends at its step rate while its links carry it (loopback: all the run)
    rates = [m.runtime.send_hz for m in sent if m.runtime is not None]
    assert rates and max(rates) == pytest.approx(1.0 / paper.dt)
    assert set(rows) == set(expected)
    if all(seen[str(v)] == steps for v in paper.formation.vessels):
        assert rows == expected
    else:  # telemetry is DROP: a loaded machine may lose a few
        for entity, n in expected.items():
            assert 0.99 * n <= rows[entity] <= n, entity


def test_a_lockstep_run_is_recorded_whole_from_the_logs(tmp_path: Path, paper: Scenario) -> None:
    """Lockstep outruns any observer: with no live viewer there is none, and the recording is
    made from the vessels' logs at the end, every step of every vessel, as simulate's is."""
    r = flotilla("run", "paper", "--out", str(tmp_path), "--viewer", "none", "--quiet")
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "recording.rrd"
    assert verify(rrd).returncode == 0
    assert not (tmp_path / "observer.json").exists()
    rows = temporal_rows(rrd)
    for entity in expected_entities(paper):
        assert rows[entity] == paper.steps + 1, entity
    # vessel processes never import rerun
    for v in paper.formation.vessels:
        stats = json.loads((tmp_path / "vessels" / f"{v}.json").read_text())
        assert stats["rerun_imported"] is False


def _stalled_viewer() -> socket.socket:
    """A 'viewer' that accepts the connection and never reads: the slowest viewer there is."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


@pytest.mark.serial
def test_a_stalled_viewer_never_slows_the_vessels(tmp_path: Path) -> None:
    path = variant(tmp_path, "paper", duration=6.0)
    with _stalled_viewer() as s:
        url = f"rerun+http://127.0.0.1:{s.getsockname()[1]}/proxy"
        r = flotilla("run", str(path), "--clock", "realtime", "--connect-viewer", url,
                     "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 1, r.stderr  # 6 s is too short to converge: exit 1
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["complete"]
    # a vessel held up by the viewer would miss nearly every deadline; a few misses are the
    # machine's own noise (seen as often without any viewer on a loaded 2-core machine)
    for v, s in doc["vessels"].items():
        assert s["deadline_misses"] <= 0.05 * 600, (v, s)
    for link, a in doc["links"].items():
        assert a["n"] > 550 and a["p50_ms"] < 15.0, (link, a)  # one step old, as without viewer
    # and the observer still wrote the whole recording, and left without the viewer
    seen = json.loads((tmp_path / "run" / "observer.json").read_text())["logged"]
    assert all(n >= 0.99 * 601 for n in seen.values()), seen
    assert temporal_rows(tmp_path / "run" / "recording.rrd")["/map/vessels/1"] == seen["1"]


def test_view_serves_the_web_viewer_and_stops(simulated: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch", "view", str(simulated), "--web"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        m = re.search(r"(http://127\.0\.0\.1:\d+/)\S*", line)
        assert m, line
        deadline = time.monotonic() + 20
        while True:
            try:
                with urllib.request.urlopen(m.group(1), timeout=2) as page:
                    assert page.status == 200
                    assert b"rerun" in page.read().lower()
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(15)
        assert proc.returncode == 0
    finally:
        proc.kill()
        proc.communicate()
    # the viewer it started is gone too: nothing listens there any more
    port = int(m.group(1).rsplit(":", 1)[1].strip("/"))
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
        pass


def test_view_of_a_directory_without_a_recording(tmp_path: Path) -> None:
    r = flotilla("view", str(tmp_path))
    assert r.returncode == 2 and "no recording.rrd" in r.stderr


OBSERVER_S_AGENTS = ("flotilla.agents.transport", "flotilla.agents.atomic_file",
                     "flotilla.agents.usage")


def test_the_observer_imports_only_common_and_the_transport() -> None:
    """... and agents.atomic_file, which writes its results whole, and agents.usage, its peak
    memory: leaves of the standard library alone (checked here), shared with the vessels."""
    import ast

    for leaf in ("atomic_file.py", "usage.py"):
        for node in ast.walk(ast.parse((ROOT / "agents" / leaf).read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert node.module.split(".")[0] != "flotilla", (leaf, node.module)
            if isinstance(node, ast.Import):
                assert all(a.name.split(".")[0] != "flotilla" for a in node.names), leaf
    for path in (ROOT / "observer").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                room = name.split(".")[1] if name.startswith("flotilla.") else None
                assert room not in {"launch", "leader"}, (path.name, name)
                assert room != "agents" or name.startswith(OBSERVER_S_AGENTS), (path.name, name)


def test_the_command_line_does_not_import_rerun() -> None:
    # every vessel process imports launch.cli: rerun must only come with the observer
    r = subprocess.run(
        [sys.executable, "-c", "import sys, flotilla.launch.cli; print('rerun' in sys.modules)"],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )
    assert r.stdout.strip() == "False", r.stderr


def test_a_pass_too_close_is_drawn_red_and_cleared(tmp_path: Path) -> None:
    from flotilla.common.scenario.parse import parse_scenario

    # without the safety filter, which would keep them apart
    data = scenario_data("crossing")
    data["safety"] = {**data["safety"], "filter": False}
    sc = parse_scenario(data, "crossing")
    path = variant(tmp_path, "crossing", safety=data["safety"])
    r = flotilla("simulate", str(path), "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "recording.rrd"
    assert verify(rrd).returncode == 0
    sent = simulate(sc)
    assert temporal_rows(rrd) == expected_rows(sc, sent)
    # nothing of the filter's where it is off
    filtered = ("/map/sensing", "/map/contacts", "/map/constraints", "/vessels/1/safety")
    assert not [e for e in temporal_rows(rrd) if e.startswith(filtered)]
    assert not [e for e in static_entities(rrd) if e.startswith(filtered)]
    closest = json.loads((tmp_path / "metrics.json").read_text())["closest_approach"]["closest"]
    distances = temporal_values(rrd, "/proximity/min_distance", "Scalars:scalars")
    assert len(distances) == sc.steps + 1
    assert min(v[0] for _, v in distances) == closest["distance_m"]
    safety = temporal_values(rrd, "/proximity/safety_distance", "Scalars:scalars")
    assert safety == [(0, [0.5]), (sc.steps, [0.5])]
    # the segment joins vessels 1 and 2 at every step they are too close, one stretch here
    segments = temporal_values(rrd, "/map/too_close", "LineStrips2D:strips")
    steps = [s for s, _ in segments]
    assert steps == list(range(steps[0], steps[-1] + 1))
    at = round(closest["t_s"] / sc.dt)
    assert steps[0] < at < steps[-1]
    pose = {m.vessel: m.pose for m in sent if m.step == at}
    (strip,) = dict(segments)[at]
    assert strip == [pytest.approx(pose[1][:2], abs=1e-5), pytest.approx(pose[2][:2], abs=1e-5)]
    clears = [
        s
        for c in chunks(rrd)
        if str(c.entity_path) == "/map/too_close" and not c.is_static
        for b in [c.to_record_batch()]
        if "Clear:is_recursive" in b.schema.names
        for s in b.column(b.schema.names.index("step")).to_pylist()
    ]
    assert clears == [steps[-1] + 1]


# --- the safety filter ------------------------------------------------------------------------

# head_on with a charted obstacle on vessel 1's way and one beside the leader's line
OBSTACLES = [{"center": [0.5, 2.0], "radius_m": 0.4}, {"center": [6.0, 0.8], "radius_m": 0.3}]


def static_values(rrd: Path, entity: str, component: str) -> list[object]:
    """The values of `entity`'s static `component` (e.g. "Points2D:positions")."""
    for chunk in chunks(rrd):
        if chunk.is_static and str(chunk.entity_path) == entity:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                return batch.column(batch.schema.names.index(component)).to_pylist()[-1]
    raise KeyError((entity, component))


def _recorded(tmp_path: Path, name: str, **changes: object) -> tuple[Scenario, Path,
                                                                      list[StateMessage]]:
    """A bundled scenario, changed, simulated by `flotilla simulate --engine scalar` (the
    compiled engine does not model the filter yet); its scenario, recording and messages."""
    from flotilla.launch.inputs.scenario_file import load_scenario

    path = variant(tmp_path, name, **changes)
    out = tmp_path / "run"
    r = flotilla("simulate", str(path), "--engine", "scalar", "--out", str(out))
    assert r.returncode in (0, 1), r.stderr  # converged or not: the recording is whole
    sc = load_scenario(str(path))
    rrd = out / "recording.rrd"
    assert verify(rrd).returncode == 0
    return sc, rrd, simulate(sc, "scalar")


def test_the_filter_is_drawn_where_it_binds(tmp_path: Path) -> None:
    sc, rrd, sent = _recorded(tmp_path, "head_on")
    assert temporal_rows(rrd) == expected_rows(sc, sent)
    by_step: dict[int, dict[int, StateMessage]] = defaultdict(dict)
    for m in sent:
        by_step[m.step][m.vessel] = m
    # a line from each active follower to its contact (the other follower here)
    lines = dict(temporal_values(rrd, "/map/constraints/active", "LineStrips2D:strips"))
    active = {k: [m for m in ms.values() if m.diagnostics and m.diagnostics.safety_status == 1
                  and m.diagnostics.safety_contact != NO_CONTACT]
              for k, ms in by_step.items()}
    assert any(active.values()), "head_on's filter never binds"
    for k, strips in lines.items():
        assert len(strips) == len(active[k])  # empty: cleared after a stretch
        for m, strip in zip(sorted(active[k], key=lambda m: m.vessel), strips, strict=True):
            other = by_step[k][int(m.diagnostics.safety_contact)]
            assert strip == [pytest.approx(m.pose[:2], abs=1e-5),
                             pytest.approx(other.pose[:2], abs=1e-5)]
    assert {k for k, a in active.items() if a} <= set(lines)
    # the filter's change to each input, every follower message
    changes = temporal_values(rrd, "/vessels/2/safety", "Scalars:scalars")
    d = {m.step: m.diagnostics for m in sent if m.vessel == 2}
    assert changes == [(k, [pytest.approx(d[k].safety_tau1), pytest.approx(d[k].safety_tau2)])
                       for k in sorted(d)]
    # the sensing ranges about the followers, and the contacts within them
    r = sc.safety.sensing.range_m
    assert static_values(rrd, "/map/sensing", "Ellipses2D:half_sizes") == [[r, r], [r, r]]
    centres = dict(temporal_values(rrd, "/map/sensing", "Ellipses2D:centers"))
    assert centres[100] == [pytest.approx(by_step[100][v].pose[:2], abs=1e-5) for v in (1, 2)]
    contacts = dict(temporal_values(rrd, "/map/contacts", "LineStrips2D:strips"))
    for k, strips in contacts.items():
        within = sum(math.dist(a.pose[:2], b.pose[:2]) <= r
                     for a, b in itertools.combinations(by_step[k].values(), 2))
        assert len(strips) == within, k
    assert {len(s) for s in contacts.values()} >= {2, 3}  # the followers come into range


def test_obstacles_are_drawn_with_the_lines_to_their_edges(tmp_path: Path) -> None:
    sc, rrd, sent = _recorded(tmp_path, "head_on", obstacle=OBSTACLES, duration=12.0)
    assert temporal_rows(rrd) == expected_rows(sc, sent)
    assert static_values(rrd, "/map/obstacles", "Points2D:positions") == [
        pytest.approx(o["center"]) for o in OBSTACLES]
    assert static_values(rrd, "/map/obstacles", "Points2D:radii") == pytest.approx([0.4, 0.3])
    assert static_values(rrd, "/map/obstacles", "Points2D:labels") == ["obstacle 0", "obstacle 1"]
    # vessel 1 steers round obstacle 0: its line ends on the obstacle's edge
    bound = [(m.step, m.pose) for m in sent if m.vessel == 1 and m.diagnostics
             and m.diagnostics.safety_status > 0 and m.diagnostics.safety_contact == -1]
    assert bound, "vessel 1's filter never binds on obstacle 0"
    lines = dict(temporal_values(rrd, "/map/constraints/active", "LineStrips2D:strips"))
    for k, pose in bound[:: max(1, len(bound) // 10)]:
        ((own, edge),) = [s for s in lines[k] if s[0] == pytest.approx(pose[:2], abs=1e-5)]
        assert math.dist(edge, (0.5, 2.0)) == pytest.approx(0.4, abs=1e-5)
        assert math.dist(own, edge) == pytest.approx(math.dist(pose[:2], (0.5, 2.0)) - 0.4,
                                                     abs=1e-5)
    # each follower's contacts: the vessels, and every obstacle whose edge is within range
    contacts = dict(temporal_values(rrd, "/map/contacts", "LineStrips2D:strips"))
    r = sc.safety.sensing.range_m
    for k, strips in contacts.items():
        ms = [m for m in sent if m.step == k]
        near = sum(math.dist(m.pose[:2], o["center"]) - o["radius_m"] <= r
                   for m in ms if m.vessel != 0 for o in OBSTACLES)
        vessels = sum(math.dist(a.pose[:2], b.pose[:2]) <= r
                      for a, b in itertools.combinations(ms, 2))
        assert len(strips) == near + vessels, k
        assert near  # obstacle 0 is within 5 m of both followers throughout
