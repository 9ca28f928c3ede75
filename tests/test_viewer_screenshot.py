"""A real screenshot of the Rerun web viewer showing a recording, taken by headless Chromium.

Skips only when no Chromium is installed (``.ci/install-browser`` installs Debian's). The
picture is kept at ``runs/test-artifacts/viewer.png`` for people to look at.
"""

from __future__ import annotations

import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

from tests.viewer_screenshot import (
    INSTALL_HINT,
    browser_available,
    colour_share,
    image_is_not_blank,
    image_stats,
    rerun_binary,
    screenshot_recording,
)

# one browser at a time: two Rerun web viewers and two Chromiums at once on two cores rendered
# too late for the screenshot's deadline (make test runs the suite on every core)
pytestmark = pytest.mark.xdist_group("browser")

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "runs" / "test-artifacts"
STEPS = 60
REFERENCE_BLUE = (40, 120, 255)
VESSEL_COLOURS = ((230, 60, 50), (40, 180, 80), (240, 170, 20))


def write_recording(path: Path) -> Path:
    """A small fleet: a leader path, three vessels, their headings and two metrics."""
    rec = rr.RecordingStream("flotilla_viewer_test", recording_id="viewer-screenshot-test")
    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/map", name="map"),
            rrb.TimeSeriesView(origin="/metrics", name="metrics"),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
    rec.save(path, default_blueprint=blueprint)

    t = np.linspace(0.0, 2.0 * math.pi, 200)
    reference = np.column_stack([40.0 * np.cos(t), 25.0 * np.sin(2.0 * t)])
    rec.log("map/reference", rr.LineStrips2D([reference], colors=[REFERENCE_BLUE]), static=True)
    rec.log(
        "map/obstacles",
        rr.Points2D([[-20.0, 10.0], [25.0, -12.0]], radii=3.0, colors=[[120, 120, 120]]),
        static=True,
    )
    colours = np.array(VESSEL_COLOURS, dtype=np.uint8)
    offsets = np.array([[0.0, 0.0], [-6.0, 4.0], [-6.0, -4.0]])
    for step in range(STEPS):
        rec.set_time("step", sequence=step)
        k = step * (len(t) - 1) // (STEPS - 1)
        positions = reference[k] + offsets
        tangent = reference[min(k + 1, len(t) - 1)] - reference[max(k - 1, 0)]
        heading = tangent / (np.linalg.norm(tangent) or 1.0) * 6.0
        rec.log("map/vessels", rr.Points2D(positions, radii=1.5, colors=colours))
        rec.log(
            "map/headings",
            rr.Arrows2D(origins=positions, vectors=np.repeat([heading], 3, axis=0), colors=colours),
        )
        rec.log("metrics/formation_error", rr.Scalars(2.0 * math.exp(-step / 15.0)))
        rec.log("metrics/speed", rr.Scalars(1.0 + 0.3 * math.sin(step / 5.0)))
    rec.flush()
    rec.disconnect()
    return path


@pytest.fixture(scope="module")
def chromium() -> str:
    found = browser_available()
    if found is None:
        pytest.skip(f"Chromium is not installed, so no viewer screenshot: {INSTALL_HINT}")
    return found


def test_recording_verifies(tmp_path: Path) -> None:
    rrd = write_recording(tmp_path / "viewer.rrd")
    env = dict(os.environ, CI=os.environ.get("CI") or "1")  # no analytics from the CLI
    done = subprocess.run(
        [rerun_binary(), "rrd", "verify", str(rrd)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "verified without error" in done.stdout + done.stderr

    store = rr.chunk.RrdReader(rrd).stream().collect()
    entities = {column.entity_path for column in store.schema().component_columns()}
    assert {"/map/vessels", "/map/headings", "/map/reference", "/metrics/speed"} <= entities


def test_blank_pictures_fail(tmp_path: Path) -> None:
    from PIL import Image, ImageDraw

    blank = tmp_path / "blank.png"
    Image.new("RGB", (1600, 1000), (255, 255, 255)).save(blank)
    assert not image_is_not_blank(blank)

    # Like the viewer's loading screen: dark page, one line of grey text.
    loading = tmp_path / "loading.png"
    im = Image.new("RGB", (1600, 1000), (13, 16, 17))
    ImageDraw.Draw(im).text((700, 500), "Loading Application Bundle... 100%", fill=(255, 255, 255))
    im.save(loading)
    assert not image_is_not_blank(loading)


def reference_and_vessels_drawn(png: Path | bytes) -> bool:
    """What was logged is drawn: the reference path (~0.7 % of a 1000 x 625 picture) and each
    vessel (~0.04 %)."""
    return colour_share(png, REFERENCE_BLUE) > 0.001 and all(
        colour_share(png, colour) > 0.0001 for colour in VESSEL_COLOURS
    )


def test_viewer_screenshot_shows_the_recording(chromium: str, tmp_path: Path) -> None:
    """1000 x 625, as below: the software rasterizer draws a frame in some 5 s of a loaded core
    at this size, 10-16 s at 1600 x 1000. The first capture that shows everything checked here
    is taken (the timeline may still be playing: the vessels are drawn wherever they are)."""
    rrd = write_recording(tmp_path / "viewer.rrd")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)

    shot = screenshot_recording(rrd, tmp_path / "viewer.png", width=1000, height=625,
                                shows=reference_and_vessels_drawn, settled=False)

    stats = image_stats(shot)
    (ARTIFACTS / "viewer.png").write_bytes(shot.read_bytes())
    assert (stats["width"], stats["height"]) == (1000, 625)
    assert image_is_not_blank(shot), stats
    assert colour_share(shot, REFERENCE_BLUE) > 0.001, "reference path not drawn"
    for colour in VESSEL_COLOURS:
        assert colour_share(shot, colour) > 0.0001, f"vessel {colour} not drawn"


def test_viewer_screenshot_of_a_flotilla_run(chromium: str, tmp_path: Path) -> None:
    """The paper's run as Flotilla records it, in the web viewer with Flotilla's blueprint."""
    from flotilla.observer.rerun_log import rgb
    from tests.cli_helpers import flotilla

    r = flotilla("simulate", "paper", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr

    def every_vessel_drawn(png: Path | bytes) -> bool:
        return all(colour_share(png, rgb(v)) > 0.0001 for v in (1, 2, 3, 4))

    # 1000 x 625: the software rasterizer draws a frame of this recording in some 4 s at this
    # size, 12-16 s at 1600 x 1000, and a loaded 2-core machine takes twice that. The viewer
    # plays the recording as it loads, so an early frame shows short trails: wait for all four,
    # and take the first capture that shows them (all that is checked here).
    shot = screenshot_recording(
        tmp_path / "recording.rrd",
        tmp_path / "paper.png",
        width=1000,
        height=625,
        timeout=150.0,
        shows=every_vessel_drawn,
        settled=False,
    )
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "paper-viewer.png").write_bytes(shot.read_bytes())
    assert image_is_not_blank(shot)
    for v in (1, 2, 3, 4):
        assert colour_share(shot, rgb(v)) > 0.0001, f"vessel {v} not drawn"
