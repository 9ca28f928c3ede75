"""Reading a scenario file: TOML syntax errors and scenario errors alike become ScenarioError."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from flotilla.agents import atomic_file
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.table import ScenarioError

SCENARIO_DIR = Path(__file__).parents[1] / "scenarios"  # launch/scenarios
COMMANDS_DIR = SCENARIO_DIR / "commands"  # scripted missions for them (`--commands NAME`)


def resolve(name_or_path: str, directory: Path = SCENARIO_DIR) -> Path:
    """A path, or the name of a bundled file of `directory` (`paper` ->
    launch/scenarios/paper.toml)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix:
        return p
    return directory / f"{name_or_path}.toml"


class TomlFileError(ValueError):
    """A TOML file that cannot be read; the message names the file and why."""


def read_toml(path: Path, what: str = "file") -> dict[str, Any]:
    """The table of a TOML file, every way of failing to read it turned into one message."""
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise TomlFileError(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as exc:
        raise TomlFileError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise TomlFileError(
            f"{path}: not UTF-8 text (byte {exc.start} is {exc.object[exc.start]:#04x})"
        ) from None
    except RecursionError:  # tomllib reads nested arrays and inline tables recursively
        raise TomlFileError(f"{path}: arrays or tables nested too deeply") from None
    except IsADirectoryError:
        raise TomlFileError(f"{path}: is a directory, not a {what}") from None
    except OSError as exc:
        raise TomlFileError(f"{path}: cannot read: {exc.strerror}") from None


def load_scenario(name_or_path: str, check_reference: bool = True) -> Scenario:
    path = resolve(name_or_path)
    try:
        data = read_toml(path, "scenario file")
    except TomlFileError as exc:
        raise ScenarioError("", str(exc)) from None
    return parse_scenario(data, path.stem, check_reference)


RUN_SCENARIO = "scenario.toml"


def keep_with_run(name_or_path: str, out: Path) -> None:
    """Copy the scenario into the run directory, so that a run can be read (plotted, viewed,
    re-run) on its own."""
    source, kept = resolve(name_or_path), out / RUN_SCENARIO
    if kept.exists() and kept.resolve() == source.resolve():
        return  # re-run from the run directory's own copy
    atomic_file.copy_file(source, kept)


def load_run_scenario(run_dir: Path) -> Scenario:
    """The scenario a run directory was made with."""
    path = run_dir / RUN_SCENARIO
    if not path.exists():
        raise ScenarioError("", f"{run_dir}: not a run directory (no {RUN_SCENARIO})")
    return load_scenario(str(path), check_reference=False)
