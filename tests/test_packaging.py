"""How Flotilla installs: one import namespace, flotilla.*, over the rooms at the repository's
root (pyproject.toml), safe beside a sourced ROS 2 environment, as an editable install and as a
wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from tests.cli_helpers import ROOT

ROOMS = ("agents", "common", "launch", "leader", "observer")
BIN = Path(sys.executable).parent


def test_the_package_list_names_every_package_of_every_room() -> None:
    """setuptools is given the packages by name (a mapped layout has no discovery): one left
    out would be missing from the wheel, while the editable install still found it."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {
        "flotilla." + ".".join(init.parent.relative_to(ROOT).parts)
        for room in ROOMS
        for init in (ROOT / room).rglob("__init__.py")
    }
    assert set(config["packages"]) == on_disk | {"flotilla.launch.scenarios"}
    assert config["package-dir"] == {f"flotilla.{room}": room for room in ROOMS}
    assert sorted((ROOT / "launch" / "scenarios").glob("*.toml"))  # the data package's data


def ros2_like_path(tmp: Path) -> Path:
    """A directory that holds its own top-level `launch` and `common` packages, as a sourced
    ROS 2 environment puts ros2launch's `launch` first on PYTHONPATH."""
    shadow = tmp / "ros2" / "site-packages"
    for name in ("launch", "common"):
        (shadow / name).mkdir(parents=True)
        (shadow / name / "__init__.py").write_text(f"WHO = 'the other {name}'\n")
    return shadow


@pytest.mark.slow
def test_flotilla_runs_beside_another_top_level_launch_package(tmp_path: Path) -> None:
    shadow = ros2_like_path(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(shadow)}

    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=240)

    other = run(sys.executable, "-c", "import launch, common; print(launch.WHO, common.WHO)")
    assert other.stdout.strip() == "the other launch the other common", other.stderr
    assert run(str(BIN / "flotilla"), "--help").returncode == 0
    sim = run(str(BIN / "flotilla"), "simulate", "paper", "--out", str(tmp_path / "sim"))
    assert sim.returncode == 0, sim.stderr
    # every vessel process inherits the environment: they must all find flotilla.* too
    fleet = run(str(BIN / "flotilla"), "run", "paper", "--out", str(tmp_path / "run"),
                "--quiet", "--viewer", "none")
    assert fleet.returncode == 0, fleet.stderr
    assert (tmp_path / "run" / "metrics.json").exists()


@pytest.mark.slow
def test_a_built_wheel_installs_and_runs_in_a_fresh_venv(tmp_path: Path) -> None:
    """The wheel alone, not the repository: the fresh venv sees this venv's dependencies (a
    path line in a .pth) but not its editable install of Flotilla (a .pth in a directory that
    a path line adds is not read), and runs from a directory outside the repository."""
    wheels = tmp_path / "wheels"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
         "-w", str(wheels), str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("flotilla-*.whl")
    venv = tmp_path / "venv"
    # no pip of its own (seeding one is most of a venv's making): this venv's pip installs
    # into it with --python, which runs pip in the fresh interpreter, seeing only the fresh
    # venv's packages, before the fresh venv can see this venv: a pip that saw this venv's
    # editable Flotilla would uninstall it to install the wheel
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    fresh = venv / "bin" / "python"
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(fresh), "install", "--no-deps",
         "--no-index", "-q", str(wheel)],
        capture_output=True, text=True, timeout=300,
    )
    assert installed.returncode == 0, installed.stderr
    fresh_site = subprocess.run(
        [str(fresh), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()
    (Path(fresh_site) / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    where = subprocess.run(
        [str(fresh), "-c", "import flotilla.common.control.controller as c; print(c.__file__)"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )
    assert where.stdout.strip().startswith(str(venv)), (where.stdout, where.stderr)
    # the interpreted engine: numba keys its cache by the source file's path, so the compiled
    # one would compile the kernel afresh here (half a minute of a loaded core), and it is the
    # same package's code either way
    sim = subprocess.run(
        [str(fresh), "-m", "flotilla.launch", "simulate", "paper", "--engine", "scalar",
         "--out", str(tmp_path / "p")],
        cwd=tmp_path, capture_output=True, text=True, timeout=240,
    )
    assert sim.returncode == 0, sim.stderr
    assert "converged" in sim.stdout
