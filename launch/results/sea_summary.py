"""The sea of a run in its results: metrics.json's `vessel_types`, `current`, `wind` and
`plant`, and the summary's one line naming them where they are not the defaults."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

from flotilla.common.plant.current import Current
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.scenario.sea import WindConfig

MODEL_VESSELS = ("paper", "model")  # what a follower without a `type` is (Scenario.model_vessel)
VESSELS_SHOWN = 12  # the summary names each follower's type up to this many, then counts them


def sea_document(scenario: Scenario) -> dict[str, Any]:
    """metrics.json's sea: each follower's type, the current and the wind (None: still water,
    no air) and the plant."""
    sea = scenario.sea
    plant = sea.plant
    return {
        "vessel_types": {str(v): f.hull.name for v, f in sorted(scenario.followers.items())},
        "current": None if sea.current.peak_speed_m_s == 0.0 else current_document(sea.current),
        "wind": None if sea.wind is None else wind_document(sea.wind),
        "plant": {"model": plant.model, "error": plant.error, "error_seed": plant.error_seed},
    }


def current_document(c: Current) -> dict[str, Any]:
    v = c.variation
    variation = None if v is None else {
        "period_s": v.period_s, "speed_fraction": v.speed_fraction, "swing_deg": v.swing_deg
    }
    return {"speed_m_s": c.speed_m_s, "towards_deg": c.towards_deg, "variation": variation}


def wind_document(w: WindConfig) -> dict[str, Any]:
    return {"speed_m_s": w.speed_m_s, "towards_deg": w.towards_deg,
            "gust_speed_m_s": w.gust_speed_m_s}


def plus_minus(fraction: float) -> str:
    """A model error as the summaries write it: 0.3 is "±30 %"."""
    return f"±{fraction * 100:g} %"


def sea_line(doc: Mapping[str, Any]) -> str | None:
    """"sea: current ...; wind ...; plant ...; types: ..." for what is not the default (still
    water, no wind, the full plant without error, every follower the scenario's model vessel);
    None if all is."""
    parts = [
        _current_text(doc.get("current")),
        _wind_text(doc.get("wind")),
        _plant_text(doc.get("plant")),
        _types_text(doc.get("vessel_types")),
    ]
    shown = [p for p in parts if p]
    return "sea: " + "; ".join(shown) if shown else None


def _current_text(c: Mapping[str, Any] | None) -> str:
    if not c:
        return ""
    text = f"current {c['speed_m_s']:g} m/s towards {c['towards_deg']:g} deg"
    v = c.get("variation")
    return text + (f" (varying over {v['period_s']:g} s)" if v else "")


def _wind_text(w: Mapping[str, Any] | None) -> str:
    if not w:
        return ""
    text = f"wind {w['speed_m_s']:g} m/s towards {w['towards_deg']:g} deg"
    if w["speed_m_s"] == 0.0:
        text = "still air"
    gusts = w.get("gust_speed_m_s") or 0.0
    return text + (f", gusts {gusts:g} m/s" if gusts else "")


def _plant_text(p: Mapping[str, Any] | None) -> str:
    if not p or (p["model"] == "full" and not p["error"]):
        return ""
    error = f", error {plus_minus(p['error'])} (seed {p['error_seed']})" if p["error"] else ""
    return f"plant {p['model']}{error}"


def _types_text(types: Mapping[str, str] | None) -> str:
    if not types:
        return ""
    names = set(types.values())
    if len(names) == 1 and names <= set(MODEL_VESSELS):
        return ""
    if len(types) <= VESSELS_SHOWN:
        return "types: " + ", ".join(f"{v} {name}" for v, name in types.items())
    counts = Counter(types.values()).most_common()
    return "types: " + ", ".join(f"{n} × {name}" for name, n in counts)
