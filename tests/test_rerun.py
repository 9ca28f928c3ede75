"""The Rerun recording: what is in it, read back with Rerun's own reader."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from common.config import Scenario
from tests.cli_helpers import ROOT, flotilla, variant
from tests.rrd_helpers import static_entities, temporal_rows, verify


def expected_entities(sc: Scenario) -> set[str]:
    names = {f"/map/vessels/{v}" for v in sc.formation.vessels}
    names |= {f"/errors/position/{e.follower}_from_{e.neighbour}" for e in sc.formation.edges}
    names |= {f"/errors/heading/{e.follower}_from_{e.neighbour}" for e in sc.formation.edges}
    for v in sc.formation.followers:
        names |= {f"/vessels/{v}/{k}" for k in ("z", "s", "tau", "law")}
    return names


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    r = flotilla("simulate", "paper", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_simulate_records_every_vessel_and_every_step(simulated: Path, paper: Scenario) -> None:
    rrd = simulated / "recording.rrd"
    assert verify(rrd).returncode == 0
    rows = temporal_rows(rrd)
    for entity in expected_entities(paper):
        assert rows[entity] == paper.steps + 1, entity
    assert {"/map/reference", "/map/trails/1"} <= static_entities(rrd)
    for entity in ("/map/slots", "/map/formation", "/map/graph"):
        assert rows[entity] > 0, entity


def test_lockstep_run_records_what_the_observer_saw(tmp_path: Path, paper: Scenario) -> None:
    r = flotilla("run", "paper", "--out", str(tmp_path), "--viewer", "none", "--quiet")
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "recording.rrd"
    assert verify(rrd).returncode == 0
    seen = json.loads((tmp_path / "observer.json").read_text())["logged"]
    rows = temporal_rows(rrd)
    assert set(seen) == {str(v) for v in paper.formation.vessels}
    for v in paper.formation.vessels:
        assert rows[f"/map/vessels/{v}"] == seen[str(v)] <= paper.steps + 1
        assert seen[str(v)] > 0.5 * paper.steps  # DROP may lose some in lockstep, not most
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


def test_view_serves_the_web_viewer_and_stops(simulated: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "launch", "view", str(simulated), "--web"],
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
