"""The static figures (launch/results/figures.py) from a real run directory."""

from __future__ import annotations

import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from flotilla.common.results.palette import vessel_colour
from flotilla.launch.errors import UsageError
from flotilla.launch.inputs.scenario_file import load_run_scenario
from flotilla.launch.results.figures import (
    OBSTACLE_FILL,
    PIXELS,
    TOO_CLOSE_COLOUR,
    edge_styles,
    hybrid_intervals,
    write_figures,
)
from flotilla.launch.results.files import read_record

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("figures") / "paper"
    # The real command line, so the figures read exactly what a user's run directory holds.
    proc = subprocess.run(
        [sys.executable, "-m", "flotilla.launch", "simulate", "paper", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def figures(run_dir: Path) -> list[Path]:
    return write_figures(run_dir)


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the IHDR chunk, which a valid PNG has first."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def test_writes_both_figures_into_the_run_directory(run_dir: Path, figures: list[Path]) -> None:
    assert figures == [run_dir / "errors.png", run_dir / "paths.png"]
    assert all(p.is_file() for p in figures)


def test_figures_are_pngs_of_the_fixed_size(figures: list[Path]) -> None:
    assert PIXELS == (1600, 1000)
    for p in figures:
        assert png_size(p) == PIXELS, p.name
        img = imread(p)
        assert img.shape[:2] == (PIXELS[1], PIXELS[0]), p.name


def test_figures_are_not_blank(figures: list[Path]) -> None:
    for p in figures:
        rgb = imread(p)[:, :, :3]
        assert rgb.std() > 0.05, f"{p.name} is nearly uniform"
        # Quantised to 8 bits, a drawing with coloured curves, text and antialiasing has many
        # distinct colours; a blank or single-colour canvas has one or two.
        q = (rgb * 255).round().astype(np.int64)
        colours = np.unique((q[..., 0] << 16) | (q[..., 1] << 8) | q[..., 2])
        assert len(colours) > 200, p.name
        drawn = np.stack([(colours >> 16) & 255, (colours >> 8) & 255, colours & 255], axis=1)
        # Every follower's colour is drawn somewhere (as a curve or a marker).
        for v in (1, 2, 3, 4):
            target = np.array([int(vessel_colour(v)[k : k + 2], 16) for k in (1, 3, 5)])
            assert (np.abs(drawn - target).max(axis=1) <= 3).any(), (p.name, v)


def test_vessel_colours() -> None:
    assert vessel_colour(0) == "#000000"
    followers = [vessel_colour(v) for v in range(1, 16)]
    assert len(set(followers)) == 15
    assert all(c.startswith("#") and len(c) == 7 for c in followers)
    assert "#000000" not in followers
    # Stable by id, whatever the fleet: the Rerun viewer relies on it.
    assert vessel_colour(3) == vessel_colour(3)


def test_edge_styles_are_distinct_and_follow_the_follower(run_dir: Path) -> None:
    formation = load_run_scenario(run_dir).formation
    styles = edge_styles(formation)
    assert set(styles) == {e.name for e in formation.edges}
    assert len(set(styles.values())) == len(styles)
    # Each follower's first in-edge wears the follower's colour, as its path does.
    for v in formation.followers:
        assert styles[formation.in_edges[v][0].name][0] == vessel_colour(v)
    vessel_colours = {vessel_colour(v) for v in formation.vessels}
    assert styles["4<-3"][0] not in vessel_colours


def test_hybrid_intervals_of_the_paper_run(run_dir: Path) -> None:
    scenario = load_run_scenario(run_dir)
    record = read_record(run_dir / "trajectory.csv", scenario.dt)
    spans = hybrid_intervals(record, scenario.dt)
    # At rest (omega = 0) every follower starts on the hybrid law and leaves it within a second.
    assert spans and spans[0][0] == 0.0
    assert all(t0 < t1 <= 1.0 for t0, t1 in spans)


def test_missing_directory_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no such run directory"):
        write_figures(tmp_path / "nowhere")


def test_empty_directory_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"trajectory\.csv.*scenario\.toml"):
        write_figures(tmp_path)


def test_directory_without_trajectory_is_a_usage_error(tmp_path: Path, run_dir: Path) -> None:
    shutil.copyfile(run_dir / "scenario.toml", tmp_path / "scenario.toml")
    with pytest.raises(UsageError, match=r"no trajectory\.csv"):
        write_figures(tmp_path)
    assert not (tmp_path / "errors.png").exists()


def test_directory_without_scenario_is_a_usage_error(tmp_path: Path, run_dir: Path) -> None:
    shutil.copyfile(run_dir / "trajectory.csv", tmp_path / "trajectory.csv")
    with pytest.raises(UsageError, match=r"no scenario\.toml"):
        write_figures(tmp_path)


def test_figures_without_metrics_json(tmp_path: Path, run_dir: Path) -> None:
    # A run stopped before its metrics were written can still be plotted.
    for name in ("trajectory.csv", "scenario.toml"):
        shutil.copyfile(run_dir / name, tmp_path / name)
    for p in write_figures(tmp_path):
        assert png_size(p) == PIXELS


def _pixels_of(path: Path, hex_colour: str) -> int:
    rgb = (imread(path)[:, :, :3] * 255).round().astype(np.int64)
    target = np.array([int(hex_colour[k : k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(rgb - target).max(axis=2) <= 3).sum())


def _has_colour(path: Path, hex_colour: str) -> bool:
    return _pixels_of(path, hex_colour) > 0


def _variant(tmp_path: Path, name: str, **changes: object) -> Path:
    from tests.cli_helpers import variant

    return variant(tmp_path, name, **changes)


def test_paths_mark_a_pass_too_close_in_red(tmp_path: Path, figures: list[Path]) -> None:
    # the crossing scenario without its safety filter passes closer than the safety distance,
    # the paper's does not
    from tests.conftest import scenario_data

    safety = {**scenario_data("crossing")["safety"], "filter": False}
    out = tmp_path / "crossing"
    proc = subprocess.run(
        [sys.executable, "-m", "flotilla.launch",
         "simulate", str(_variant(tmp_path, "crossing", safety=safety)), "--out", str(out),
         "--plot"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    paths = out / "paths.png"
    assert png_size(paths) == PIXELS
    assert _has_colour(paths, TOO_CLOSE_COLOUR)
    assert not _has_colour(figures[1], TOO_CLOSE_COLOUR)


def test_paths_draw_the_charted_obstacles(tmp_path: Path, figures: list[Path]) -> None:
    obstacles = [{"center": [0.5, 2.0], "radius_m": 0.4}, {"center": [6.0, 0.8], "radius_m": 0.3}]
    out = tmp_path / "obstacles"
    # --engine scalar: the compiled engine does not model the filter yet
    proc = subprocess.run(
        [sys.executable, "-m", "flotilla.launch", "simulate",
         str(_variant(tmp_path, "head_on", obstacle=obstacles, duration=12.0)), "--out",
         str(out), "--plot", "--engine", "scalar"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode in (0, 1), proc.stderr  # 12 s: converged or not
    paths = out / "paths.png"
    assert png_size(paths) == PIXELS
    # two discs of 0.4 and 0.3 m (and the legend's key) on a map some 12 m wide
    filled = _pixels_of(paths, OBSTACLE_FILL)
    assert filled > 1500, filled
    # the paper's has none: a few pixels of that shade where lines blend, no disc
    assert _pixels_of(figures[1], OBSTACLE_FILL) < 100
