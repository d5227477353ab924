"""Training that drops a checked term when the model with it fails the closed-loop check."""

from __future__ import annotations

import dataclasses

import numpy as np

from ebs_surrogate.closedloop.checked_fit import fit_checked, runs_with_findings
from ebs_surrogate.closedloop.model_check import closed_loop_check
from ebs_surrogate.identification.regressors import PRESETS
from ebs_surrogate.runtime.narx import NarxStructure, Term

from .models import ACT_IN, ACT_OUT, servo_plant_model

PRESSURE_TERM = Term("actuator_pressure", 1)
FULL = NarxStructure(ACT_IN, ACT_OUT, (Term("plunger_cmd", 1), Term("actuator_volume", 1),
                                       PRESSURE_TERM))


def _stalling(at: float = 60.0) -> object:
    """A plant model held at ``at`` bar although its training data reach 225 bar."""
    return dataclasses.replace(servo_plant_model(0.0), output_limits=(
        np.array([-np.inf, -np.inf]), np.array([at, np.inf])))


class _Fits:
    """A stand-in for training: the structure with the pressure term gives ``with_term``, the
    one without it ``without`` (a model that passes by default)."""

    def __init__(self, with_term: object, without: object | None = None) -> None:
        self.with_term = with_term
        self.without = servo_plant_model(0.0) if without is None else without
        self.calls: list[tuple[tuple[str, ...], tuple[int, ...]]] = []

    def __call__(self, st: NarxStructure, mfs: tuple[int, ...]) -> tuple[object, str]:
        self.calls.append((tuple(st.term_names()), mfs))
        model = self.with_term if PRESSURE_TERM in st.terms else self.without
        model = dataclasses.replace(model, metrics={})  # a fresh model from every run
        return model, f"result {len(self.calls)}"


def test_a_checked_term_that_makes_the_model_stall_is_dropped():
    fits = _Fits(_stalling())
    kept = fit_checked(fits, FULL, (3, 4, 1), checked=[PRESSURE_TERM])
    assert fits.calls == [(tuple(FULL.term_names()), (3, 4, 1)),
                          (("plunger_cmd(k-1)", "actuator_volume(k-1)"), (3, 4))]
    assert kept.dropped == ("actuator_pressure(k-1)",) and kept.result == "result 2"
    assert kept.structure.term_names() == ["plunger_cmd(k-1)", "actuator_volume(k-1)"]
    assert kept.n_mfs == (3, 4)
    assert len(kept.because) == 1 and "STALLS" in kept.because[0]
    assert kept.model.metrics["dropped_terms"] == {"terms": ["actuator_pressure(k-1)"],
                                                   "because": kept.because}
    # the kept model's own check is stored and clean
    assert kept.check["verdicts"] == [] and kept.model.metrics["closed_loop_check"] is kept.check
    assert kept.model.metrics["model_verdicts"] == []


def test_the_term_is_kept_when_the_model_without_it_fails_the_check_in_more_runs():
    # with the term the model stalls on the steps above 60 bar, without it above 20 bar
    fits = _Fits(_stalling(60.0), without=_stalling(20.0))
    kept = fit_checked(fits, FULL, (3, 4, 1), checked=[PRESSURE_TERM])
    assert len(fits.calls) == 2 and kept.result == "result 1"
    assert kept.structure is FULL and kept.n_mfs == (3, 4, 1) and kept.dropped == ()
    assert kept.retained == ("actuator_pressure(k-1)",)
    assert runs_with_findings(kept.check) < runs_with_findings(
        closed_loop_check(_stalling(20.0)))
    assert "STALLS" in kept.because[0] and "STALLS" in kept.without[0]
    assert kept.because != kept.without  # the counts of the two checks differ
    assert kept.model.metrics["retained_terms"] == {
        "terms": ["actuator_pressure(k-1)"], "because": kept.because,
        "without_them": kept.without}
    assert "dropped_terms" not in kept.model.metrics
    assert kept.model.metrics["closed_loop_check"] is kept.check


def test_the_term_is_dropped_when_the_model_without_it_fails_in_fewer_runs():
    fits = _Fits(_stalling(20.0), without=_stalling(60.0))
    kept = fit_checked(fits, FULL, (3, 4, 1), checked=[PRESSURE_TERM])
    assert kept.dropped == ("actuator_pressure(k-1)",) and kept.retained == ()
    assert kept.result == "result 2" and kept.check["verdicts"] == kept.without
    assert "retained_terms" not in kept.model.metrics


def test_runs_with_findings_counts_each_run_once():
    check = {"below_floor": ["a", "b"], "at_bound": ["b"],
             "stalled": ["c: 0 -> 100 bar, at most 50.0 bar"],
             "dipped": ["a: 0 -> 100 bar, fell by 20.0 bar", "d: 0 -> 90 bar, fell by 9.5 bar"],
             "sagged": ["e: 0 -> 190 bar, fell to -0.4 bar 2.36 s after the step",
                        "c: 0 -> 100 bar, fell to 10.0 bar 1.00 s after the step"]}
    assert runs_with_findings(check) == 5
    assert runs_with_findings({"skipped": "no plant interface"}) == 0


def test_a_model_that_passes_keeps_its_checked_terms():
    fits = _Fits(servo_plant_model(0.0))
    kept = fit_checked(fits, FULL, (3, 4, 1), checked=[PRESSURE_TERM])
    assert len(fits.calls) == 1 and kept.dropped == () and kept.because == []
    assert kept.structure is FULL and kept.n_mfs == (3, 4, 1)
    assert "dropped_terms" not in kept.model.metrics


def test_without_checked_terms_a_failing_model_is_kept_with_its_verdict():
    fits = _Fits(_stalling())
    kept = fit_checked(fits, FULL, (3, 4, 1))
    assert len(fits.calls) == 1 and kept.dropped == ()
    assert any("STALLS" in v for v in kept.model.metrics["model_verdicts"])


def test_the_actuator_preset_checks_its_fed_back_pressure():
    preset = PRESETS["actuator"]
    st = preset.structure()
    assert st.terms[-1] == PRESSURE_TERM and preset.checked_terms == (PRESSURE_TERM,)
    assert len(preset.n_mfs) == len(st.terms) and preset.n_mfs[-1] == 1


def _train_with_check(edit, short_dir, tmp_path, monkeypatch, capsys):
    """``train --preset actuator`` with each closed-loop check passed through ``edit(report,
    model)``; returns train's stderr and the model document it wrote."""
    import json

    from ebs_surrogate.cli import main
    from ebs_surrogate.closedloop import checked_fit

    real = checked_fit.record_closed_loop_check

    def check(model):
        rep = real(model)
        edit(rep, model)
        return rep

    monkeypatch.setattr(checked_fit, "record_closed_loop_check", check)
    out = tmp_path / "act.json"
    assert main(["train", "--data", str(short_dir / "train.csv"), "--preset", "actuator",
                 "--max-iter", "2", "--sim-max-iter", "1", "--out", str(out)]) == 0
    return capsys.readouterr().err, json.loads(out.read_text())


def test_train_says_when_it_dropped_the_preset_s_checked_term(short_dir, tmp_path, monkeypatch,
                                                              capsys):
    """The CLI wiring: a check that fails every model with the fed-back pressure."""
    def stalls(rep, model):
        if PRESSURE_TERM in model.structure.terms:
            rep["verdicts"] = ["the model STALLS (a stand-in)"]

    err, doc = _train_with_check(stalls, short_dir, tmp_path, monkeypatch, capsys)
    assert ("the model with actuator_pressure(k-1) failed the closed-loop check (the model "
            "STALLS (a stand-in)); trained again without it") in err
    assert [t["signal"] for t in doc["structure"]["terms"]] == [
        "plunger_cmd", "actuator_volume", "actuator_volume"]
    assert doc["canfis"]["n_mfs"] == [3, 4, 1]
    assert doc["metrics"]["dropped_terms"] == {"terms": ["actuator_pressure(k-1)"],
                                               "because": ["the model STALLS (a stand-in)"]}


def test_train_says_when_it_kept_the_checked_term_of_a_failing_model(short_dir, tmp_path,
                                                                    monkeypatch, capsys):
    """The CLI wiring: the model without the fed-back pressure fails in more runs."""
    def stalls_more_without(rep, model):
        n = 1 if PRESSURE_TERM in model.structure.terms else 2
        # the stand-in's findings only: what the real check finds on these short data depends
        # on the fit, and runs_with_findings counts every kind
        for key in ("below_floor", "at_bound", "dipped", "sagged"):
            rep[key] = []
        rep["stalled"] = [f"step_{i}: 0 -> 100 bar, at most 50.0 bar" for i in range(n)]
        rep["verdicts"] = [f"the model STALLS in {n} runs (a stand-in)"]

    err, doc = _train_with_check(stalls_more_without, short_dir, tmp_path, monkeypatch, capsys)
    assert ("the model with actuator_pressure(k-1) failed the closed-loop check (the model "
            "STALLS in 1 runs (a stand-in)); the model trained without it failed it in more "
            "runs (the model STALLS in 2 runs (a stand-in)), so the model with it is kept") in err
    assert "trained again without it" not in err
    assert [t["signal"] for t in doc["structure"]["terms"]][-1] == "actuator_pressure"
    assert doc["metrics"]["retained_terms"]["terms"] == ["actuator_pressure(k-1)"]
    assert "dropped_terms" not in doc["metrics"]


def test_train_notes_only_the_kept_fit_s_convergence(short_dir, tmp_path, monkeypatch, capsys):
    """A ConvergenceWarning of the fit that training discarded is not reported for the model
    it kept (here: only the fit with the fed-back pressure warns, and it is dropped)."""
    import warnings

    from ebs_surrogate.errors import ConvergenceWarning
    from ebs_surrogate.identification import identify

    real_train = identify.train_model

    def train(records, structure, *args, **kwargs):
        if PRESSURE_TERM in structure.terms:
            warnings.warn("stopped at max_iter (a stand-in)", ConvergenceWarning, stacklevel=2)
        return real_train(records, structure, *args, **kwargs)

    monkeypatch.setattr(identify, "train_model", train)

    def passes(rep, model):  # every model passes: the one with the term is kept
        for key in ("verdicts", "below_floor", "at_bound", "stalled", "dipped"):
            rep[key] = []

    err, _ = _train_with_check(passes, short_dir, tmp_path, monkeypatch, capsys)
    assert "the one-step fit stopped after --max-iter 2 iterations" in err

    def stalls(rep, model):  # wraps the check above (a second patch of the same name)
        if PRESSURE_TERM in model.structure.terms:
            rep["verdicts"] = ["the model STALLS (a stand-in)"]
            rep["stalled"] = ["step_0: 0 -> 100 bar, at most 50.0 bar"]

    err, _ = _train_with_check(stalls, short_dir, tmp_path, monkeypatch, capsys)
    assert "trained again without it" in err
    assert "stopped after --max-iter" not in err


def test_list_terms_marks_the_checked_term(short_dir, capsys):
    from ebs_surrogate.cli import main

    assert main(["train", "--data", str(short_dir / "train.csv"), "--preset", "actuator",
                 "--list-terms"]) == 0
    lines = capsys.readouterr().out.splitlines()
    marked = [ln for ln in lines if "dropped if the model with it fails" in ln]
    assert len(marked) == 1 and "actuator_pressure(k-1)" in marked[0]


def test_the_report_says_which_model_training_kept():
    from ebs_surrogate.reporting.report import _dropped_text

    term = "actuator_pressure(k-1)"
    kept = {"retained_terms": {"terms": [term], "because": ["it STALLS"],
                               "without_them": ["it RUNS AWAY"]},
            "dropped_terms": {"terms": [], "because": []}}
    text = _dropped_text(kept)
    assert text.startswith(f"**Trained with `{term}` although the model with it failed")
    assert "(it STALLS)" in text and "(it RUNS AWAY)" in text
    dropped = {"dropped_terms": {"terms": [term], "because": ["it STALLS"]},
               "retained_terms": {"terms": [], "because": [], "without_them": []}}
    assert _dropped_text(dropped).startswith(f"**Trained without `{term}`:**")
    assert _dropped_text({"dropped_terms": {"terms": []}}) == ""
