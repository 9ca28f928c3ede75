"""A study's picture: `monte_carlo.png` beside `monte_carlo.json`, `sweep.png` beside
`sweep.json`.

The initial-condition map of a Monte Carlo: each draw at what it drew (every follower's start,
or the current's velocity where the starts were kept), coloured by the draw's settle time,
the draws that did not converge marked; beside it, the spread of the settle times. Drawn from
monte_carlo.json alone, so that it shows what the study recorded.

A sweep's heat map: the final error of every condition over the axes swept, the conditions
that did not converge hatched; past two axes, a map per combination of the others.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.colors import Colormap, LogNorm, to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from flotilla.launch.results.figures import DPI, FIGSIZE_IN, _new_figure, _save

MONTE_CARLO_PNG = "monte_carlo.png"
FAILED_COLOUR = "#d62728"
SETTLE_MAP = "viridis"


def write_monte_carlo_figure(doc: Mapping[str, Any], path: Path) -> Path:
    """Write the study of `doc` (a monte_carlo.json) to `path` (1600 x 1000 px)."""
    runs: Sequence[Mapping[str, Any]] = doc["runs"]
    fig = _new_figure()
    left, right = fig.subplots(1, 2, width_ratios=(1.35, 1.0))
    settles = np.array([r["settle_time_s"] if r["converged"] else math.nan for r in runs],
                       dtype=float)
    done = np.isfinite(settles)
    lo, hi = (float(np.min(settles[done])), float(np.max(settles[done]))) if done.any() else (0, 1)
    mapped = _initial_condition_map(left, doc, runs, settles, lo, max(hi, lo + 1e-9))
    if mapped is not None:
        fig.colorbar(mapped, ax=left, label="settle time (s)", shrink=0.85)
    _settle_spread(right, settles, len(runs))
    rate = doc["convergence_rate"]
    compiled = sum(r.get("engine") == "compiled" for r in runs)
    fig.suptitle(f"{doc['scenario']}: {len(runs)} draws ({compiled} on the compiled engine), "
                 f"{int(done.sum())} converged ({rate:.0%})")
    _save(fig, path)
    return path


def _initial_condition_map(
    ax: Axes, doc: Mapping[str, Any], runs: Sequence[Mapping[str, Any]], settles: np.ndarray,
    lo: float, hi: float,
) -> Any:
    """Each draw where it started (its followers' starts), else its current's velocity, else
    its number; the colour is its settle time, a cross a draw that did not converge."""
    points, owner = [], []
    if not doc.get("keep_poses", True):
        ax.set_title("initial positions of every follower, every draw")
        ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal")
        for i, r in enumerate(runs):
            for pose in r.get("initial_poses", {}).values():
                points.append(pose[:2])
                owner.append(i)
    elif doc.get("current_max") is not None:
        ax.set_title("the current of every draw: its velocity in the map frame")
        ax.set(xlabel="x (m/s)", ylabel="y (m/s)", aspect="equal")
        for i, r in enumerate(runs):
            c = r["current"]
            a = math.radians(c["towards_deg"])
            points.append((c["speed_m_s"] * math.cos(a), c["speed_m_s"] * math.sin(a)))
            owner.append(i)
    else:  # a draw that did not settle is drawn at the top, as a cross
        ax.set_title("settle time of every draw")
        ax.set(xlabel="draw", ylabel="settle time (s)")
        points = [(i, s if math.isfinite(s) else hi) for i, s in enumerate(settles)]
        owner = list(range(len(runs)))
    xy = np.array(points, dtype=float).reshape(-1, 2)
    who = np.array(owner, dtype=int)
    if len(xy) == 0:
        return None
    ok = np.isfinite(settles[who])
    mapped = ax.scatter(xy[ok, 0], xy[ok, 1], c=settles[who][ok], cmap=SETTLE_MAP, vmin=lo,
                        vmax=hi, s=_marker_size(len(xy)), linewidths=0)
    if (~ok).any():
        ax.scatter(xy[~ok, 0], xy[~ok, 1], marker="x", color=FAILED_COLOUR,
                   s=4 * _marker_size(len(xy)), label="did not converge", linewidths=1.2)
        ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return mapped


def _marker_size(points: int) -> float:
    return float(min(36.0, max(2.0, 4000.0 / max(points, 1))))


def _settle_spread(ax: Axes, settles: np.ndarray, draws: int) -> None:
    done = settles[np.isfinite(settles)]
    failed = draws - len(done)
    ax.set_title("settle times" + (f" ({failed} did not converge)" if failed else ""))
    ax.set(xlabel="settle time (s)", ylabel="draws")
    if len(done):
        ax.hist(done, bins=min(40, max(5, int(math.sqrt(len(done))))), color="#4c72b0")
        for q, style in ((50, "-"), (90, "--")):
            v = float(np.percentile(done, q))
            ax.axvline(v, color="0.2", linestyle=style, linewidth=1.0, label=f"{q}th pct {v:.1f} s")
        ax.legend(loc="upper right")
    ax.grid(alpha=0.3)


SWEEP_PNG = "sweep.png"
ERROR_MAP = "viridis"
NO_RESULT_COLOUR = "0.8"  # a condition whose run gave no error (a lockstep fleet that failed)


@dataclass(frozen=True)
class SweepAxis:
    """A condition's field a sweep can vary, as its picture labels it."""

    key: str  # in sweep.json's conditions
    name: str
    unit: str  # "" for none
    scale: float = 1.0  # drawn in `unit`: a loss probability as a percentage

    @property
    def label(self) -> str:
        return f"{self.name} ({self.unit})" if self.unit else self.name

    def value(self, v: Any) -> str:
        if isinstance(v, bool):
            return "on" if v else "off"
        return f"{v * self.scale:g}"

    def named(self, v: Any) -> str:
        """'loss 10 %', 'compensation on'"""
        return f"{self.name} {self.value(v)}" + (f" {self.unit}" if self.unit else "")


SWEEP_AXES = (
    SweepAxis("delay_ms", "delay", "ms"),
    SweepAxis("loss", "loss", "%", 100.0),
    SweepAxis("jitter_ms", "jitter", "ms"),
    SweepAxis("current_m_s", "current", "m/s"),
    SweepAxis("towards_deg", "current towards", "deg"),
    SweepAxis("compensate", "compensation", ""),
)

_Swept = tuple[SweepAxis, list[Any]]  # an axis and its values, ascending


@dataclass(frozen=True)
class SweepMaps:
    """How a sweep is drawn: the axes each heat map spans (across, then up: the two of the
    most values) and the others, a map per combination of their values (`combos`)."""

    spans: list[_Swept]
    others: list[_Swept]
    combos: list[tuple[Any, ...]]


def sweep_maps(rows: Sequence[Mapping[str, Any]]) -> SweepMaps:
    """The maps of a sweep's conditions (sweep.json's): an axis of one value is no axis."""
    swept = [(a, sorted({r[a.key] for r in rows})) for a in SWEEP_AXES]
    swept = [s for s in swept if len(s[1]) > 1]
    spans = sorted(swept, key=lambda s: -len(s[1]))[:2]  # stable: ties in SWEEP_AXES' order
    others = sorted((s for s in swept if s not in spans), key=lambda s: len(s[1]))
    return SweepMaps(spans, others, list(itertools.product(*(vs for _, vs in others))))


def write_sweep_figure(doc: Mapping[str, Any], path: Path) -> Path:
    """Write the sweep of `doc` (a sweep.json) to `path` (1600 x 1000 px): each condition's
    final error, a cell of a heat map over the two axes of the most values, one map per
    combination of the values of the other axes (sweep_maps)."""
    rows: Sequence[Mapping[str, Any]] = doc["conditions"]
    maps = sweep_maps(rows)
    spans, others, combos = maps.spans, maps.others, maps.combos
    nrows, ncols = _panel_grid(others, len(combos))
    cells = _sweep_cells(rows, spans, others)
    tolerance_mm = 1000.0 * doc["tolerance_m"]
    norm = _error_norm(cells, tolerance_mm)
    fig = _new_figure()
    panels = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
    across, up = (len(spans[k][1]) if len(spans) > k else 1 for k in (0, 1))
    font = _cell_font(across * ncols, up * nrows)
    mesh = None
    for k, ax in enumerate(panels.flat):
        if k >= len(combos):
            ax.set_visible(False)
            continue
        combo = combos[k]
        mesh = _sweep_map(ax, cells, combo, spans, norm, font)
        if others:
            ax.set_title(_panel_title(others, combo, ncols), fontsize=10)
        if k + ncols >= len(combos):  # the lowest map of its column
            ax.set_xlabel(spans[0][0].label if spans else "one condition")
        if k % ncols == 0 and len(spans) > 1:
            ax.set_ylabel(spans[1][0].label)
    assert mesh is not None
    _error_bar(fig, mesh, panels, tolerance_mm)
    _sweep_legend(fig, cells)
    converged = sum(bool(r["converged"]) for r in rows)
    compiled = sum(r.get("engine") == "compiled" for r in rows)
    fig.suptitle(f"{doc['scenario']}: {len(rows)} condition{'s' * (len(rows) != 1)}, "
                 f"{converged} converged (tolerance {tolerance_mm:g} mm); "
                 f"{compiled} on the compiled engine")
    _save(fig, path)
    return path


def _error_bar(fig: Figure, mesh: Any, panels: Any, tolerance_mm: float) -> None:
    """The colour bar of the final error, in plain millimetres, the tolerance marked on it."""
    bar = fig.colorbar(mesh, ax=panels, label="final error (mm)", shrink=0.9)
    bar.ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    bar.ax.yaxis.set_minor_formatter(NullFormatter())
    bar.ax.axhline(tolerance_mm, color="white", linewidth=2.5)
    bar.ax.axhline(tolerance_mm, color="black", linewidth=1.0)
    bar.ax.annotate("tolerance", xy=(0.0, tolerance_mm), xycoords=("axes fraction", "data"),
                    xytext=(-3, 0), textcoords="offset points", ha="right", va="center",
                    fontsize=8)


def _panel_title(others: Sequence[_Swept], combo: tuple[Any, ...], ncols: int) -> str:
    """The other axes' values of a map, on a line if it fits above the map, else one a line."""
    parts = [a.named(v) for (a, _), v in zip(others, combo, strict=True)]
    line = ", ".join(parts)
    # a character of 10 points is some 13 px wide; a map is a column's width, about
    fits = len(line) * 13.0 <= FIGSIZE_IN[0] * DPI * 0.8 / ncols
    return line if fits else "\n".join(parts)


def _panel_grid(others: Sequence[_Swept], panels: int) -> tuple[int, int]:
    """Rows and columns of maps: a table of them where two axes are left (the one of more
    values across), else as square as the panels allow."""
    if len(others) == 2:
        return len(others[0][1]), len(others[1][1])
    ncols = panels if panels <= 3 else math.ceil(math.sqrt(panels))
    return math.ceil(panels / ncols), ncols


@dataclass(frozen=True)
class _Cell:
    error_mm: float  # inf: the run gave none
    settle_s: float | None
    converged: bool


def _sweep_cells(
    rows: Sequence[Mapping[str, Any]], spans: Sequence[_Swept], others: Sequence[_Swept]
) -> dict[tuple[Any, ...], _Cell]:
    """Each condition's cell, by its values of the spanning axes (across, then up; None where
    there is no such axis) and then of the others'."""
    span_keys = [a.key for a, _ in spans] + [None] * (2 - len(spans))
    cells = {}
    for r in rows:
        error = r["final_error_m"]
        where = (*(None if k is None else r[k] for k in span_keys), *(r[a.key] for a, _ in others))
        cells[where] = _Cell(math.inf if error is None else 1000.0 * error, r["settle_time_s"],
                             bool(r["converged"]))
    return cells


def _error_norm(cells: Mapping[tuple[Any, ...], _Cell], tolerance_mm: float) -> LogNorm:
    """A log scale over every final error and the tolerance (so that a map shows which side of
    it a condition is on); errors span decades, from rounding to the formation lost."""
    errors = [c.error_mm for c in cells.values() if math.isfinite(c.error_mm) and c.error_mm > 0]
    lo, hi = min([*errors, tolerance_mm]), max([*errors, tolerance_mm])
    if hi <= lo * 1.01:
        lo, hi = lo / 2.0, hi * 2.0
    return LogNorm(lo, hi)


@dataclass(frozen=True)
class _CellFont:
    points: float  # 0: no text, the cells are too small for it
    settle: bool  # the settle time under the error, where it fits


def _cell_font(across: int, up: int) -> _CellFont:
    """A cell's text, from its size in pixels, about, with `across` x `up` cells on the
    canvas: the error and the settle time, else the error alone, else none."""
    width_px = FIGSIZE_IN[0] * DPI * 0.8 / across
    height_px = FIGSIZE_IN[1] * DPI * 0.8 / up
    # per point of font: a line of up to 13 characters some 20 px wide, two lines 7 px high;
    # the error alone (up to 7 characters) 11 px wide, 4 px high
    both = min(10.0, width_px / 20.0, height_px / 7.0)
    alone = min(10.0, width_px / 11.0, height_px / 4.0)
    if both >= 6.0:
        return _CellFont(both, True)
    return _CellFont(alone if alone >= 5.0 else 0.0, False)


def _sweep_map(
    ax: Axes, cells: Mapping[tuple[Any, ...], _Cell], combo: tuple[Any, ...],
    spans: Sequence[_Swept], norm: LogNorm, font: _CellFont,
) -> Any:
    """One heat map: the cells of the conditions with the other axes' values `combo`."""
    xs = spans[0][1] if spans else [None]
    ys = spans[1][1] if len(spans) > 1 else [None]
    grid = np.full((len(ys), len(xs)), math.nan)
    cmap, floor = _error_cmap(), cast(float, norm.vmin)  # an error of 0 drawn as the least
    for (j, y), (i, x) in itertools.product(enumerate(ys), enumerate(xs)):
        cell = cells.get((x, y, *combo))
        if cell is None:
            continue
        grid[j, i] = max(cell.error_mm, floor)
        if not cell.converged:
            ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1.0, 1.0, fill=False, hatch="///",
                                   edgecolor=FAILED_COLOUR, linewidth=1.5, zorder=2))
        if font.points:
            shade = (cmap(norm(grid[j, i])) if math.isfinite(cell.error_mm)
                     else to_rgba(NO_RESULT_COLOUR))
            ax.text(i, j, _cell_text(cell, font.settle), ha="center", va="center",
                    fontsize=font.points, zorder=3,
                    color="white" if _luminance(shade) < 0.5 else "black",
                    bbox={"boxstyle": "round,pad=0.2", "facecolor": shade, "linewidth": 0})
    mesh = ax.pcolormesh(np.arange(len(xs) + 1) - 0.5, np.arange(len(ys) + 1) - 0.5,
                         np.ma.masked_invalid(grid), cmap=cmap, norm=norm)
    ax.set_xticks(range(len(xs)), [spans[0][0].value(x) for x in xs] if spans else [""])
    ax.set_yticks(range(len(ys)), [spans[1][0].value(y) for y in ys] if len(spans) > 1 else [""])
    ax.tick_params(length=0)
    return mesh


def _error_cmap() -> Colormap:
    return colormaps[ERROR_MAP].with_extremes(bad=NO_RESULT_COLOUR)


def _cell_text(cell: _Cell, settle: bool) -> str:
    """'65.5 mm' or '1.64 m', over 'settles 10.9 s' or 'never settles' if `settle`; or
    'no result'."""
    if not math.isfinite(cell.error_mm):
        return "no result"
    error = f"{cell.error_mm:.3g} mm" if cell.error_mm < 1000.0 else f"{cell.error_mm / 1000:.2f} m"
    if not settle:
        return error
    return error + ("\nnever settles" if cell.settle_s is None else
                    f"\nsettles {cell.settle_s:.1f} s")


def _luminance(rgba: Sequence[float]) -> float:
    return 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2]


def _sweep_legend(fig: Figure, cells: Mapping[tuple[Any, ...], _Cell]) -> None:
    handles = []
    if any(not c.converged for c in cells.values()):
        handles.append(Patch(facecolor="none", edgecolor=FAILED_COLOUR, hatch="///",
                             label="did not converge"))
    if any(not math.isfinite(c.error_mm) for c in cells.values()):
        handles.append(Patch(facecolor=NO_RESULT_COLOUR, label="no result"))
    if handles:
        fig.legend(handles=handles, loc="outside lower right", ncols=len(handles))
