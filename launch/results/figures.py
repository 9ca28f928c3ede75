"""The paper's static figures from a run directory: formation errors over time (its Fig. 3,
`errors.png`) and the paths of the vessels (its Fig. 4, `paths.png`).

Everything is read back through the project's own readers (scenario.toml, trajectory.csv,
metrics.json), so a figure shows exactly what the run recorded and what its metrics measured.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerPatch
from matplotlib.lines import Line2D
from matplotlib.markers import MarkerStyle
from matplotlib.patches import Circle, FancyArrowPatch, Patch
from matplotlib.path import Path as MplPath
from matplotlib.transforms import Affine2D

from flotilla.agents import atomic_file
from flotilla.common.formation.graph import LEADER, Formation
from flotilla.common.results.metrics import EdgeSeries, edge_series
from flotilla.common.results.palette import vessel_colour
from flotilla.common.results.proximity import Approach, ClosestApproach
from flotilla.common.results.record import LAW_CODE, NO_LAW, RunRecord
from flotilla.common.safety.sensing import Obstacle
from flotilla.common.scenario.scenario import Scenario
from flotilla.launch.results.files import run_approach
from flotilla.launch.results.saved_run import read_run

ERRORS_PNG = "errors.png"
PATHS_PNG = "paths.png"

# 10 x 6.25 in at 160 dpi is 1600 x 1000 px: large enough for a 14-vessel legend, small enough
# in inches that the default font sizes read like a printed figure's.
FIGSIZE_IN = (10.0, 6.25)
DPI = 160
PIXELS = (round(FIGSIZE_IN[0] * DPI), round(FIGSIZE_IN[1] * DPI))

# The log panel's floor: the leader's own edges reach 1e-12 m, and decades of rounding noise
# below a nanometre only squeeze the decades where convergence happens.
_LOG_FLOOR_M = 1e-9

_FORMATION_FILL = "#ececec"
_FORMATION_EDGE = "#b0b0b0"
_LINK_ARROW = "-|>,head_length=5,head_width=2.5"
_LINK_COLOUR = "0.25"
_LINK_WIDTH = 0.8
# Amber: apart from every vessel colour and from the greys of the reference lines.
_HYBRID_SHADE = "#f2b134"
_HYBRID_STRIP = 0.045  # of the panel height
# Dash-dot, so the tolerance never reads as a dashed (second in-neighbour) edge.
_TOLERANCE_DASH = (0, (7, 2, 1.5, 2))

# The closest approach: the two positions joined, dark grey; a pair closer than the safety
# distance in a red brighter than any vessel's (vessel 4 is #d62728), on a white outline.
_CLOSEST_COLOUR = "0.15"
TOO_CLOSE_COLOUR = "#ff1a1a"
_TOO_CLOSE_DRAWN = 10  # violations drawn at most (every one is counted in metrics.json)

# Charted obstacles: a slate fill apart from every vessel colour, the formation's light grey
# and the too-close red, under the paths (a path through one shows)
OBSTACLE_FILL = "#9fb0bf"
_OBSTACLE_EDGE = "#3d4d5c"

# Points, for the pose markers' size (their area, as matplotlib's `s` wants it, is the square).
_POSE_MARKER_PT = 11.0
# A boat-like triangle pointing along +x; rotated by theta it shows the heading.
_BOAT = np.array([[1.0, 0.0], [-0.7, 0.6], [-0.4, 0.0], [-0.7, -0.6], [1.0, 0.0]])


def write_figures(run_dir: Path) -> list[Path]:
    """Write `run_dir/errors.png` and `run_dir/paths.png` (1600 x 1000 px) and return them."""
    run_dir = Path(run_dir)
    scenario, record, doc = read_run(run_dir)
    series = edge_series(scenario.formation, record, scenario.schedule)
    errors = run_dir / ERRORS_PNG
    paths = run_dir / PATHS_PNG
    _save(_errors_figure(scenario, series, doc, hybrid_intervals(record, scenario.dt)), errors)
    _save(_paths_figure(scenario, record, doc, run_approach(scenario, record)), paths)
    return [errors, paths]


def _new_figure() -> Figure:
    # A bare Figure on its own Agg canvas, never pyplot and never matplotlib.use(): no global
    # state leaks between calls, and a caller's interactive backend is left alone.
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> None:
    # No bbox_inches="tight": it would change the pixel size; constrained layout already keeps
    # every label inside the fixed canvas.
    # as PATH.partial, renamed when whole: a killed `plot` leaves no cut png
    with atomic_file.writing(path) as partial:
        fig.savefig(partial, dpi=DPI, format="png", facecolor="white")


def _run_label(scenario: Scenario, doc: Mapping[str, Any]) -> str:
    mode = doc.get("mode")
    return f"{scenario.name} ({mode})" if mode else scenario.name


def _titled(title: str, verdict: str) -> str:
    """The title and its verdict, on two lines where one would run into the outside legend."""
    if not verdict:
        return title
    return f"{title}: {verdict}" if len(title) + len(verdict) < 80 else f"{title}:\n{verdict}"


def _verdict(doc: Mapping[str, Any]) -> str:
    if "converged" not in doc:
        return ""
    settle = doc.get("settle_time_s")
    if doc["converged"] and settle is not None:
        return f"converged, settled at {settle:.2f} s"
    return "NOT converged"


# --- errors.png -------------------------------------------------------------------------------


def edge_styles(formation: Formation) -> dict[str, tuple[str, str]]:
    """(colour, linestyle) per edge name, every edge distinct.

    A follower's first in-edge takes the follower's own colour, so the error curve of vessel i
    matches its path in paths.png; a second or later in-edge takes a colour no vessel of this
    fleet uses, dashed, so two edges into one follower never look alike.
    """
    styles: dict[str, tuple[str, str]] = {}
    spare = max(formation.vessels) + 1
    for v in formation.followers:
        for k, e in enumerate(formation.in_edges[v]):
            if k == 0:
                styles[e.name] = (vessel_colour(v), "-")
            else:
                styles[e.name] = (vessel_colour(spare), "--")
                spare += 1
    return styles


def _finite(a: np.ndarray) -> np.ndarray:
    # A diverged edge records inf or NaN; as NaN it is a gap in the curve instead of breaking
    # the autoscale.
    return np.where(np.isfinite(a), a, np.nan)


def hybrid_intervals(record: RunRecord, dt: float) -> list[tuple[float, float]]:
    """The time intervals [t0, t1) during which at least one follower ran the hybrid law.

    The hybrid law (|omega| below the singularity threshold) leaves the lateral error free, and
    switching back to the sliding law kicks the errors up; shading these intervals explains the
    steps in the log panel.
    """
    controlled = record.law != NO_LAW
    rows = np.nonzero(controlled.any(axis=1))[0]
    # a step's time: that of any of its controlled vessels (they share it)
    times = np.where(controlled, record.track.t, np.nan)[rows]
    times = times[np.arange(len(rows)), np.argmax(controlled[rows], axis=1)].tolist()
    hybrid = (record.law[rows] == LAW_CODE["hybrid"]).any(axis=1).tolist()
    out: list[tuple[float, float]] = []
    start: float | None = None
    prev = 0.0
    for h, t in zip(hybrid, times, strict=True):
        if h and start is None:
            start = t
        elif not h and start is not None:
            out.append((start, t))
            start = None
        prev = t
    if start is not None:
        out.append((start, prev + dt))
    return out


def _errors_figure(
    scenario: Scenario,
    series: Sequence[EdgeSeries],
    doc: Mapping[str, Any],
    hybrid: Sequence[tuple[float, float]] = (),
) -> Figure:
    fig = _new_figure()
    # The paper's two panels plus the position error on a log scale: the linear panel shows the
    # transient (metres), the log panel whether and how fast it converges (mm and below).
    ax_pos, ax_log, ax_head = fig.subplots(3, 1, sharex=True, height_ratios=(1.0, 1.0, 0.9))
    styles = edge_styles(scenario.formation)
    tol = scenario.metrics.tolerance_m
    smallest = math.inf
    for s in series:
        colour, ls = styles[s.name]
        pos = _finite(s.position)
        kw: dict[str, Any] = {"color": colour, "linestyle": ls, "linewidth": 1.3}
        ax_pos.plot(s.t, pos, label=s.name, **kw)
        ax_log.plot(s.t, pos, **kw)
        ax_head.plot(s.t, _finite(s.heading), **kw)
        positive = pos[np.isfinite(pos) & (pos > 0.0)]
        if positive.size:
            smallest = min(smallest, float(positive.min()))

    for ax in (ax_pos, ax_log):
        ax.axhline(tol, color="0.3", linestyle=_TOLERANCE_DASH, linewidth=1.0, zorder=1)
    ax_pos.plot(
        [], [], color="0.3", linestyle=_TOLERANCE_DASH, linewidth=1.0, label=f"tolerance {tol:g} m"
    )
    settle = doc.get("settle_time_s")
    if doc.get("converged") and settle is not None:
        for ax in (ax_pos, ax_log, ax_head):
            ax.axvline(settle, color="0.55", linestyle=":", linewidth=1.0, zorder=1)
        ax_pos.plot(
            [],
            [],
            color="0.55",
            linestyle=":",
            linewidth=1.0,
            label=f"fleet settled {settle:.2f} s",
        )

    # A strip along each panel's top edge, not a full-height band: on the straight line the law
    # is hybrid throughout, and a band would tint the whole plot.
    for t0, t1 in hybrid:
        for ax in (ax_pos, ax_log, ax_head):
            ax.axvspan(
                t0,
                t1,
                ymin=1.0 - _HYBRID_STRIP,
                ymax=1.0,
                facecolor=_HYBRID_SHADE,
                edgecolor="none",
                zorder=0.6,
            )
    if hybrid:
        ax_pos.fill_between([], [], facecolor=_HYBRID_SHADE, label="hybrid law (any follower)")

    ax_pos.set_ylabel("position error\n$|(\\tilde q_{ij})_{xy}|$ [m]")
    ax_pos.set_ylim(bottom=0.0)
    ax_log.set_yscale("log")
    floor = max(smallest, _LOG_FLOOR_M) if math.isfinite(smallest) else _LOG_FLOOR_M
    # At least a decade under the tolerance, so that its line is never the axis' own edge.
    floor = min(floor, tol / 10.0)
    ax_log.set_ylim(bottom=10.0 ** math.floor(math.log10(floor)))
    ax_log.set_ylabel("position error [m]\n(log scale)")
    ax_head.axhline(0.0, color="0.75", linewidth=0.8, zorder=1)
    ax_head.set_ylabel("heading error\n$(\\tilde q_{ij})_\\theta$ [rad]")
    ax_head.set_xlabel("time t [s]")
    t_end = max((float(s.t[-1]) for s in series if len(s.t)), default=scenario.duration)
    ax_head.set_xlim(0.0, t_end)
    for ax in (ax_pos, ax_log, ax_head):
        _headroom(ax, 2.0 * _HYBRID_STRIP)
        ax.grid(True, which="major", color="0.9", linewidth=0.8)
        ax.set_axisbelow(True)
    ax_log.grid(True, which="minor", axis="y", color="0.95", linewidth=0.5)

    # Over the axes, not fig.suptitle: a figure-wide title would run into the outside legend.
    title = f"Formation errors, {_run_label(scenario, doc)}"
    verdict = _verdict(doc)
    ax_pos.set_title(_titled(title, verdict))
    handles, labels = ax_pos.get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="outside right upper",
        title="edge i<-j",
        ncols=_legend_columns(len(handles)),
        fontsize="small",
        frameon=False,
    )
    return fig


def _headroom(ax: Axes, fraction: float) -> None:
    # Room above the data for the hybrid-law strip, so that it never sits on a curve.
    lo, hi = ax.get_ylim()
    if ax.get_yscale() == "log":
        ax.set_ylim(lo, hi * (hi / lo) ** fraction)
    else:
        ax.set_ylim(lo, hi + fraction * (hi - lo))


def _legend_columns(entries: int) -> int:
    # About 22 entries fit one column of the 1000 px canvas at the small font.
    return 1 if entries <= 22 else 2


# --- paths.png --------------------------------------------------------------------------------


def _oriented_marker(theta: float) -> MarkerStyle:
    # The marker's path is rotated in display space, which is the data's rotation because the
    # axes are kept at equal aspect.
    return MarkerStyle(MplPath(_BOAT, closed=True), transform=Affine2D().rotate(theta))


def _polygon_order(formation: Formation, slots: Mapping[int, tuple[float, float]]) -> list[int]:
    """Vessels of the formation outline, in the order of their `slots` around its centre.

    The followers, ordered by the angle of their slot about the followers' centroid; the leader
    joins the outline when its slot lies outside the followers' polygon (the tip of a V), so
    that the outline is the formation's shape rather than a chord across it.
    """
    followers = list(formation.followers)
    if len(followers) < 2:
        return [LEADER, *followers]

    def around(vessels: list[int]) -> list[int]:
        pts = np.array([slots[v] for v in vessels], dtype=float)
        c = pts.mean(axis=0)
        ang = np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0])
        dist = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
        return [vessels[i] for i in np.lexsort((dist, ang))]

    ring = around(followers)
    if len(ring) >= 3:
        outline = MplPath(np.array([slots[v] for v in ring], dtype=float), closed=False)
        if outline.contains_point(slots[LEADER]):
            return ring
    return around([LEADER, *followers])


def _paths_figure(
    scenario: Scenario,
    record: RunRecord,
    doc: Mapping[str, Any],
    approach: ClosestApproach | None = None,
) -> Figure:
    formation = scenario.formation
    tr = record.track
    poses = {
        v: tr.pose[tr.present[:, c], c] for v, c in tr.column.items() if tr.present[:, c].any()
    }
    t_final = float(np.nanmax(tr.t))

    fig = _new_figure()
    ax = fig.subplots()
    ax.set_aspect("equal", adjustable="datalim")
    marker_area = _POSE_MARKER_PT**2

    # Bottom to top: obstacles, formation fill, paths, links, slots, poses; the poses are what
    # a reader compares with the slots, so nothing may hide them.
    obstacle_keys = _obstacles(ax, scenario.safety.obstacles)
    for v, p in poses.items():
        colour = vessel_colour(v)
        if v == LEADER:
            # Solid and heavier, not dashed: on a closed path (the paper's circle) the dashes of
            # successive laps fall out of phase and read as a solid line anyway.
            ax.plot(
                p[:, 0],
                p[:, 1],
                color=colour,
                linewidth=1.8,
                label="leader 0 (reference)",
                zorder=3,
            )
        else:
            ax.plot(p[:, 0], p[:, 1], color=colour, linewidth=1.3, label=f"vessel {v}", zorder=2)

    final = {v: p[-1] for v, p in poses.items()}
    # the slots as the schedule has them at the end (formation changes move them)
    slots = {v: scenario.schedule.slot(v, t_final)[0] for v in formation.vessels}
    ring = [v for v in _polygon_order(formation, slots) if v in final]
    if len(ring) >= 2:
        xy = np.array([final[v][:2] for v in [*ring, ring[0]]], dtype=float)
        # A light fill, so that the outline never reads as a link where the two coincide.
        ax.fill(
            xy[:, 0],
            xy[:, 1],
            facecolor=_FORMATION_FILL,
            edgecolor=_FORMATION_EDGE,
            linewidth=0.8,
            zorder=1,
        )

    for e in formation.edges:
        if e.neighbour in final and e.follower in final:
            ax.add_patch(
                FancyArrowPatch(
                    tuple(final[e.neighbour][:2]),
                    tuple(final[e.follower][:2]),
                    arrowstyle=_LINK_ARROW,
                    color=_LINK_COLOUR,
                    linewidth=_LINK_WIDTH,
                    shrinkA=7,
                    shrinkB=7,
                    zorder=5,
                )
            )

    if LEADER in final:
        lx, ly = final[LEADER][0], final[LEADER][1]
        for v in formation.followers:
            sx, sy = slots[v]
            ax.scatter(
                lx + sx,
                ly + sy,
                s=(1.9 * _POSE_MARKER_PT) ** 2,
                marker="o",
                facecolors="none",
                edgecolors=vessel_colour(v),
                linewidths=1.2,
                zorder=6,
            )

    for v, p in poses.items():
        colour = vessel_colour(v)
        x0, y0, th0 = p[0]
        x1, y1, th1 = p[-1]
        ax.scatter(
            x0,
            y0,
            s=marker_area,
            marker=_oriented_marker(th0),
            facecolors="white",
            edgecolors=colour,
            linewidths=1.2,
            zorder=7,
        )
        ax.scatter(
            x1,
            y1,
            s=marker_area,
            marker=_oriented_marker(th1),
            facecolors=colour,
            edgecolors=colour,
            linewidths=0.8,
            zorder=8,
        )

    approach_keys = _closest_approach(ax, record, approach) if approach is not None else []

    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, color="0.9", linewidth=0.8)
    ax.set_axisbelow(True)
    ax.margins(0.06)

    title = f"Paths of the vessels, {_run_label(scenario, doc)}, t = 0 to {t_final:g} s"
    verdict = _verdict(doc)
    ax.set_title(_titled(title, verdict))

    handles, labels = ax.get_legend_handles_labels()
    grey = "0.3"
    keys: list[tuple[Artist, str]] = [
        (
            Line2D(
                [],
                [],
                linestyle="none",
                marker=_oriented_marker(0.0),
                markersize=9,
                markerfacecolor="white",
                markeredgecolor=grey,
            ),
            "start pose (heading)",
        ),
        (
            Line2D(
                [],
                [],
                linestyle="none",
                marker=_oriented_marker(0.0),
                markersize=9,
                markerfacecolor=grey,
                markeredgecolor=grey,
            ),
            f"final pose, t = {t_final:g} s",
        ),
        (
            Line2D(
                [],
                [],
                linestyle="none",
                marker="o",
                markersize=13,
                markerfacecolor="none",
                markeredgecolor=grey,
            ),
            "desired slot (final)",
        ),
        (
            Patch(facecolor=_FORMATION_FILL, edgecolor=_FORMATION_EDGE, linewidth=0.8),
            "final formation",
        ),
        (
            FancyArrowPatch(
                (0, 0), (1, 0), arrowstyle=_LINK_ARROW, color=_LINK_COLOUR, linewidth=_LINK_WIDTH
            ),
            "link j -> i (final)",
        ),
    ]
    keys += obstacle_keys + approach_keys
    handles += [h for h, _ in keys]
    labels += [label for _, label in keys]
    fig.legend(
        handles,
        labels,
        loc="outside right upper",
        ncols=_legend_columns(len(handles)),
        fontsize="small",
        frameon=False,
        handler_map={FancyArrowPatch: HandlerPatch(patch_func=_legend_arrow)},
    )
    return fig


def _obstacles(ax: Axes, obstacles: Sequence[Obstacle]) -> list[tuple[Artist, str]]:
    """The charted obstacles, each a filled circle labelled "obstacle k" just above it (a
    small one holds no label); the legend key."""
    for k, o in enumerate(obstacles):
        ax.add_patch(Circle((o.x, o.y), o.radius_m, facecolor=OBSTACLE_FILL,
                            edgecolor=_OBSTACLE_EDGE, linewidth=1.0, zorder=0.8))
        ax.annotate(f"obstacle {k}", xy=(o.x, o.y + o.radius_m), xytext=(0, 2),
                    textcoords="offset points", ha="center", va="bottom", fontsize="small",
                    color=_OBSTACLE_EDGE, zorder=0.9)
    if not obstacles:
        return []
    key = Patch(facecolor=OBSTACLE_FILL, edgecolor=_OBSTACLE_EDGE, linewidth=1.0)
    return [(key, "charted obstacle")]


def _closest_approach(
    ax: Axes, record: RunRecord, approach: ClosestApproach
) -> list[tuple[Artist, str]]:
    """Mark the closest pair, and each pair closer than the safety distance (in red): the two
    positions at that moment, joined, each with a circle of the hull radius; the legend keys."""
    closest = approach.closest
    if closest is None:
        return []
    tr = record.track
    safety = approach.safety_distance_m
    too_close = list(approach.violations[:_TOO_CLOSE_DRAWN])
    shown = too_close if closest in too_close else [closest, *too_close]
    outline = [patheffects.withStroke(linewidth=4.0, foreground="white")]

    def at(p: Approach) -> np.ndarray:
        r = int(np.searchsorted(tr.steps, p.step))
        return tr.pose[r, [tr.column[p.a], tr.column[p.b]], :2]

    for p in shown:
        bad = p.distance_m < safety
        colour = TOO_CLOSE_COLOUR if bad else _CLOSEST_COLOUR
        xy = at(p)
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            color=colour,
            linewidth=2.0 if bad else 1.4,
            solid_capstyle="round",
            path_effects=outline,
            zorder=9,
        )
        for x, y in xy:
            ax.add_patch(
                Circle(
                    (x, y),
                    max(approach.hull_radius_m, 1e-3),
                    facecolor=(1.0, 0.1, 0.1, 0.25) if bad else "none",
                    edgecolor=colour,
                    linewidth=1.0,
                    zorder=9,
                )
            )
        if p == closest:
            text = f"closest {p.name}: {p.distance_m:.3f} m at t = {p.t_s:.2f} s"
            if bad:
                text += f"\nTOO CLOSE (safety {safety:g} m)"
            ax.annotate(
                text,
                xy=tuple(xy.mean(axis=0)),
                xytext=(18, -26),
                textcoords="offset points",
                fontsize="small",
                color=colour,
                fontweight="bold" if bad else "normal",
                bbox={"boxstyle": "round,pad=0.3", "facecolor": "white", "edgecolor": colour,
                      "linewidth": 0.8, "alpha": 0.9},
                arrowprops={"arrowstyle": "-", "color": colour, "linewidth": 0.8},
                zorder=10,
            )
    keys: list[tuple[Artist, str]] = []
    if closest.distance_m >= safety:
        keys.append(
            (
                Line2D([], [], color=_CLOSEST_COLOUR, linewidth=1.4, marker="o",
                       markerfacecolor="none", markersize=6),
                "closest approach",
            )
        )
    if too_close:
        n = approach.violation_count
        keys.append(
            (
                Line2D([], [], color=TOO_CLOSE_COLOUR, linewidth=2.0, marker="o",
                       markerfacecolor=(1.0, 0.1, 0.1, 0.25), markersize=6),
                f"< {safety:g} m: {n} pair{'s' if n > 1 else ''}",
            )
        )
    return keys


def _legend_arrow(
    legend: Any,
    orig_handle: Any,
    xdescent: float,
    ydescent: float,
    width: float,
    height: float,
    fontsize: float,
) -> FancyArrowPatch:
    # The default patch handler draws a filled box; a link should look like the arrows it keys.
    y = height / 2.0 - ydescent
    return FancyArrowPatch(
        (-xdescent, y),
        (width - xdescent, y),
        arrowstyle=_LINK_ARROW,
        color=_LINK_COLOUR,
        linewidth=_LINK_WIDTH,
        mutation_scale=1.0,
    )
