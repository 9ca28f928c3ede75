"""A study's picture: `monte_carlo.png` beside `monte_carlo.json`.

The initial-condition map of a Monte Carlo: each draw at what it drew (every follower's start,
or the current's velocity where the starts were kept), coloured by the draw's settle time,
the draws that did not converge marked; beside it, the spread of the settle times. Drawn from
monte_carlo.json alone, so that it shows what the study recorded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes

from flotilla.launch.results.figures import _new_figure, _save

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
