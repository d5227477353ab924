"""The summary and the target verdicts of a fidelity document (``fidelity.json``)."""

from __future__ import annotations

from typing import Any

from .envelope import ENVELOPE_TARGETS

__all__ = ["summarise"]


def summarise(doc: dict[str, Any]) -> None:
    """Add ``summary`` (counts, fractions, lowest pressures, the runs that left the data or
    did not complete) and ``targets`` (each target's value and verdict) to a fidelity
    document whose ``scenarios``, ``grid`` and ``held`` entries are complete."""
    cells = doc["grid"].values()
    runs = {**doc["scenarios"], **doc.get("held", {})}  # the runs scored like a scenario
    steps = [c for c in cells if c["within"] is not None]
    within = sum(1 for c in steps if c["within"])
    mins = [v for v in
            [c["surrogate"].get("min_pressure") for c in cells]
            + [s["surrogate_min_pressure"] for s in runs.values()]
            if v is not None]
    ref_mins = [v for v in
                [c["reference"].get("min_pressure") for c in cells]
                + [s["reference_min_pressure"] for s in runs.values()]
                if v is not None]
    incomplete = [name for name, s in doc["scenarios"].items()  # in the order they ran
                  if not (s["surrogate_completed"] and s.get("reference_completed", True))] + [
        c["cell"] for c in cells if not c["completed"]] + [
        name for name, s in doc.get("held", {}).items()
        if not (s["surrogate_completed"] and s.get("reference_completed", True))]
    fraction = within / len(steps) if steps else None
    lowest = min(mins) if mins else None
    doc["summary"] = {
        "scenarios": len(doc["scenarios"]),
        "scenarios_passed": sum(1 for s in doc["scenarios"].values() if s["passed"]),
        "step_cells": len(steps),
        "step_cells_within": within,
        "step_cells_within_fraction": fraction,
        "ramp_cells": len(doc["grid"]) - len(steps),
        "surrogate_min_pressure": lowest,
        "reference_min_pressure": min(ref_mins) if ref_mins else None,
        "runs_below_min_pressure": sum(
            1 for v in [c["surrogate"].get("min_pressure") for c in cells]
            + [s["surrogate_min_pressure"] for s in runs.values()]
            if v is not None and v < ENVELOPE_TARGETS["min_pressure_bar"]),
        "incomplete_runs": incomplete,
        "surrogate_extrapolated_runs": [
            name for name, s in doc["scenarios"].items() if s["surrogate_extrapolated"]]
        + [c["cell"] for c in cells if c.get("surrogate_extrapolated")]
        + [name for name, s in doc.get("held", {}).items() if s["surrogate_extrapolated"]],
        "demand_beyond_data_runs": [
            name for name, s in doc["scenarios"].items() if s.get("demand_beyond_data")]
        + [c["cell"] for c in cells if c.get("demand_beyond_data")]
        + [name for name, s in doc.get("held", {}).items() if s.get("demand_beyond_data")],
        "surrogate_limited_runs": [
            name for name, s in doc["scenarios"].items() if s.get("surrogate_limited")]
        + [c["cell"] for c in cells if c.get("surrogate_limited")]
        + [name for name, s in doc.get("held", {}).items() if s.get("surrogate_limited")],
        "held": len(doc.get("held", {})),
        "held_passed": sum(1 for s in doc.get("held", {}).values() if s["passed"]),
    }
    targets = {
        "scenarios": {"value": doc["summary"]["scenarios_passed"],
                      "target": len(doc["scenarios"]),
                      "pass": all(s["passed"] for s in doc["scenarios"].values())},
        "cells_within_fraction": {"value": fraction,
                                  "target": ENVELOPE_TARGETS["cells_within_fraction"],
                                  "pass": fraction is None or
                                  fraction >= ENVELOPE_TARGETS["cells_within_fraction"]},
        "min_pressure": {"value": lowest, "target": ENVELOPE_TARGETS["min_pressure_bar"],
                         "pass": lowest is not None
                         and lowest >= ENVELOPE_TARGETS["min_pressure_bar"]},
        "completed": {"value": len(incomplete), "target": 0, "pass": not incomplete},
    }
    if doc.get("held"):
        targets["held"] = {"value": doc["summary"]["held_passed"], "target": len(doc["held"]),
                           "pass": all(s["passed"] for s in doc["held"].values())}
    doc["targets"] = targets
    doc["passed"] = all(t["pass"] for t in targets.values())
