"""The demo report read as the brake engineer it is for: its verdict line, its words on how the
actuator model was trained and what it says about a bad model, on small summaries and records
(the whole demo runs in ``test_demo.py``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from ebs_surrogate.data import Dataset
from ebs_surrogate.reporting import report
from tests import models


def _targets(**missed: Any) -> dict[str, Any]:
    """The fidelity targets of the seed-0 demo, all met, with ``missed`` values failing."""
    t = {"scenarios": {"pass": True, "target": 8, "value": 8},
         "cells_within_fraction": {"pass": True, "target": 0.95, "value": 28 / 29},
         "held": {"pass": True, "target": 2, "value": 2},
         "min_pressure": {"pass": True, "target": -1.0, "value": -0.42},
         "completed": {"pass": True, "target": 0, "value": 0}}
    for key, value in missed.items():
        t[key] = {**t[key], "pass": False, "value": value}
    return t


def _overall(targets: dict[str, Any], faults: list[str] | None = None) -> str:
    passed = all(t["pass"] for t in targets.values())
    summary = {"fmu_checks_passed": True, "checks_passed": passed and not faults,
               "closed_loop": {"passed": passed, "targets": targets},
               "actuator": {"faults": faults or []}}
    return report._overall_lines(summary)[0]


@pytest.mark.parametrize(("key", "value", "shown"), [
    ("min_pressure", -4.15, "lowest surrogate pressure -4.15 bar (target ≥ -1.0 bar)"),
    ("completed", 2, "runs not completed 2 (target: 0)"),
    ("cells_within_fraction", 26 / 29, "envelope step cells within 89.7 % (target ≥ 95 %)"),
])
def test_the_overall_line_names_the_target_it_missed(key, value, shown):
    # A surrogate that falls to -4.15 bar (seed 2 of docs/reference_plant.md) said "FAILED"
    # beside "scenarios 8 of 8; envelope cells within 97 %; held steps 2 of 2": the floor and
    # the completed runs were not in the line, and no part said which one was missed.
    line = _overall(_targets(**{key: value}))
    assert line.startswith("**Overall: FAILED**")
    assert f"{shown}: **MISSED** (section 5)" in line
    assert line.count("**MISSED**") == 1 and line.count(": met") == 4
    assert "section 4" not in line  # the FMU checks passed


def test_the_overall_line_of_a_passed_run_names_every_target_met():
    line = _overall(_targets())
    assert line.startswith("**Overall: PASSED**")
    assert "envelope step cells within 96.6 % (target ≥ 95 %): met" in line
    assert "MISSED" not in line and "section" not in line


def test_an_actuator_model_fault_fails_the_overall_line():
    fault = "the CANFIS free run on val2 DIVERGES: ...; do not use this model"
    line = _overall(_targets(), faults=[fault])
    assert line.startswith("**Overall: FAILED**")
    assert f"actuator model: **{fault}** (section 3)" in line


def _actuator_summary(sim_message: str) -> dict[str, Any]:
    return {"actuator": {"terms": ["actuator_volume(k-1)"], "n_mfs": [2], "n_rules": 2,
                         "n_iter": 15, "focus": "simulation", "sim_n_iter": 5,
                         "sim_message": sim_message, "shrinkage": 1e-8, "fit": {},
                         "figures": {}}}


@pytest.mark.parametrize(("message", "budget"), [
    ("relative free-run cost reduction below tol=0.0001", False),
    ("mu blew up: no step lowers the free-run cost (a local minimum)", False),
    ("reached max_iter=5", True),
])
def test_the_output_error_fit_is_said_to_have_used_its_budget_only_when_it_did(message, budget):
    # The seed-0 demo printed "(relative free-run cost reduction below tol=0.0001: the
    # iteration budget, not convergence)": a fit that met its tolerance called unconverged.
    text = "\n".join(report._actuator_section(_actuator_summary(message)))
    assert f"({message}" in text
    assert ("the iteration budget, not convergence" in text) == budget


def _record(name: str, n: int = 400) -> Dataset:
    """A plunger command and the pressure and volume of a first-order actuator."""
    t = np.arange(n) * models.TS
    cmd = 5.0 + 4.0 * np.sin(2 * np.pi * 3.0 * t)
    vol = np.zeros(n)
    for k in range(1, n):
        vol[k] = vol[k - 1] + models.ALPHA * (cmd[k - 1] / models.GAIN - vol[k - 1])
    cols = {"plunger_cmd": cmd, "actuator_pressure": models.STIFF * vol,
            "actuator_volume": vol}
    return Dataset(t, cols, {k: models.UNITS[k] for k in cols}, name)


def _fitted(monkeypatch, verdicts: list[str]) -> None:
    """``train_checked`` gives a one-rule actuator model whose training found ``verdicts``."""
    from ebs_surrogate.closedloop import checked_fit

    plant = models.servo_plant_model(0.0)
    model = dataclasses.replace(plant, arx=models.zero_arx(plant.lower, plant.upper, 2),
                                metrics={"model_verdicts": verdicts, "verdicts": verdicts})
    result = SimpleNamespace(n_iter=0, best_iter=0, focus="simulation", ridge=0.0,
                             sim_cost_history=[1.0], sim_message="reached max_iter=0")
    fitted = checked_fit.CheckedFit(model, result, model.structure, (1, 1), {"runs": 0})
    monkeypatch.setattr(checked_fit, "train_checked", lambda *args, **kwargs: fitted)


def _actuator_step(root: Path) -> dict[str, Any]:
    from ebs_surrogate.reporting import demo

    (root / "models").mkdir()
    (root / "figures").mkdir()
    return demo._actuator_step(root, _record("train"), _record("steps"),
                               {"val1": _record("val1")})[2]


def test_the_demo_prints_the_arx_fit_its_verdicts_compare_with(tmp_path: Path, monkeypatch):
    # On seed 0 the ARX's guarded free run fits val2's pressure 2.50 %, its plain run 10.48 %;
    # the verdicts ("WORSE than the linear ARX ... vs ARX 10.48 % (its run without the
    # guard)") compare with the better, the table printed the other.
    from ebs_surrogate.identification import evaluation

    real = evaluation.evaluate_model

    def guard_costs_the_arx(model, dataset, **kwargs):
        rep = real(model, dataset, **kwargs)
        outs = rep["arx"]["outputs"]
        rep["arx"]["unguarded_outputs"] = {k: {**m, "fit_percent": 10.48} for k, m in outs.items()}
        rep["arx"]["outputs"] = {k: {**m, "fit_percent": 2.5} for k, m in outs.items()}
        return rep

    monkeypatch.setattr(evaluation, "evaluate_model", guard_costs_the_arx)
    _fitted(monkeypatch, [])
    summary = _actuator_step(tmp_path)
    assert summary["arx_fit"]["val1"] == {"actuator_pressure": 10.48, "actuator_volume": 10.48}
    text = "\n".join(report._actuator_section({"actuator": summary}))
    row = next(line for line in text.splitlines()
               if line.startswith("| val1 | actuator_pressure |"))
    assert row.split(" | ")[3] == "10.48"


def test_the_demo_reports_an_actuator_model_that_kept_its_untrained_start(
        tmp_path: Path, monkeypatch):
    # The demo gathered the verdicts of each record and of the closed-loop check, not those
    # training found about the model itself: a model that kept its untrained start (or the
    # ARX) was printed as an ordinary fit and the run could say PASSED.
    kept = ("training KEPT ITS UNTRAINED START (the grid partition with least-squares "
            "consequents): no iteration improved the cost it selects on")
    _fitted(monkeypatch, [kept])
    summary = _actuator_step(tmp_path)
    assert summary["verdicts"][0] == kept
    assert summary["faults"][0] == kept
    text = "\n".join(report._actuator_section({"actuator": summary}))
    assert f"**Warnings:** {kept}" in text


def _cells(line: str) -> list[str]:
    """The cells of a markdown table row (none for any other line)."""
    return [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("| ") else []


def test_a_fit_below_the_arx_is_marked_in_the_paper_table():
    # Seed 0: every paper model is WORSE than the ARX on val2's volume (89.02 % against
    # 89.08 %), which the warnings said under a table that printed 89.02 as an ordinary fit.
    fits = {"val2": {"actuator_volume": 89.02, "actuator_pressure": 93.16}}
    paper = {"fit_percent": {"2": fits, "4": {"val2": {"actuator_volume": 89.075,
                                                       "actuator_pressure": 93.18}}},
             "arx_fit_percent": {"val2": {"actuator_volume": 89.08, "actuator_pressure": 92.5}},
             "figures": {}}
    text = "\n".join(report._paper_section({"paper": paper}))
    rows = {cells[0]: cells for cells in map(_cells, text.splitlines()) if cells}
    assert rows["2"][2:4] == ["**89.02 (worse than ARX)**", "93.16"]
    assert rows["4"][2:4] == ["89.08", "93.18"]  # 0.005 points below: equal as printed


def test_a_diverging_free_run_is_marked_in_the_actuator_table():
    summary = _actuator_summary("reached max_iter=5")
    metrics = {"fit_percent": 71.3, "rmse": 9.1, "nrmse": 0.05, "max_abs_error": 180.0}
    summary["actuator"].update(
        fit={"val2": {"actuator_pressure": metrics, "actuator_volume": metrics}},
        arx_fit={"val2": {"actuator_pressure": 10.48, "actuator_volume": 93.0}},
        diverged={"val2": True}, guarded_samples={"val2": 955})
    text = "\n".join(report._actuator_section(summary))
    rows = [cells for cells in map(_cells, text.splitlines()) if cells[:1] in (["val2"], [""])]
    assert [cells[2] for cells in rows] == ["**71.30 (diverges)**", "**71.30 (diverges)**"]


def test_the_overall_line_keeps_section_5s_order_for_a_summary_read_back():
    # summary.json sorts its keys: a report rendered from it listed the targets alphabetically
    line = _overall(dict(sorted(_targets().items())))
    order = [line.index(word) for word in ("scenarios", "envelope", "held", "lowest", "runs")]
    assert order == sorted(order)
