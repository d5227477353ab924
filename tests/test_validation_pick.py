"""The validation records pick the iterate, but not one that runs away on the training records.

``train_model`` with ``validation`` keeps the simulation focus's last iterate instead of the
validation records' pick when the pick's free run runs away on a training record and the last
iterate's does not.  The fit itself is replaced here by one that returns a pick that runs away
(an AR coefficient of 1.5), so the rule is seen in isolation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ebs_surrogate.cli.train import fit_stages
from ebs_surrogate.data import Dataset
from ebs_surrogate.identification import identify
from ebs_surrogate.identification.identify import TrainingSettings, train_model
from ebs_surrogate.runtime.canfis import CanfisParams
from ebs_surrogate.runtime.narx import NarxStructure, Term

STRUCTURE = NarxStructure(("u",), ("y",), (Term("y", 1), Term("u", 1)))


def record(name: str, seed: int, n: int = 1500) -> Dataset:
    """A first-order lag driven by held random levels (a slightly saturating gain)."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1.0, 1.0, n // 50 + 1), 50)[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] + 0.1 * np.tanh(1.5 * u[k - 1])
    return Dataset(np.arange(n) * 0.01, {"u": u, "y": y}, {"u": "", "y": ""}, name)


def running_away(p: CanfisParams) -> CanfisParams:
    """``p`` with every rule ``y(k) = 1.5 y(k-1) + 0.01``: its free run grows without bound."""
    cons = np.zeros_like(p.consequents)
    cons[:, 0, 0] = 1.5
    cons[:, 2, 0] = 0.01
    return CanfisParams(p.n_mfs, p.centers, p.log_widths, cons)


@pytest.fixture()
def picks_a_runaway(monkeypatch):
    """``fit_canfis`` whose pick (iteration 1) runs away; ``last`` chooses the last iterate."""
    real = identify.fit_canfis
    state = {"last_runs_away": False}

    def fake(*args, **kwargs):
        res = real(*args, **kwargs)
        last = running_away(res.params) if state["last_runs_away"] else res.params
        return dataclasses.replace(res, params=running_away(res.params), best_iter=1,
                                   last_params=last, last_iter=7, last_kept_start=False)

    monkeypatch.setattr(identify, "fit_canfis", fake)
    return state


def train(validation: list[Dataset]):
    settings = TrainingSettings(n_mfs=(2, 1), sim_max_iter=2, max_iter=3)
    return train_model([record("train", 0)], STRUCTURE, settings, name="lag",
                       validation=validation)


def test_a_pick_that_runs_away_on_the_training_record_gives_way_to_the_last_iterate(
    picks_a_runaway,
):
    model, result = train([record("val", 1)])
    assert result.best_iter == 7
    assert model.provenance["fit"]["best_iter"] == 7
    assert model.provenance["fit"]["rejected_pick"] == {"iteration": 1,
                                                       "runs_away_on": ["train"]}
    assert not model.metrics["training"][0]["diverged"]
    assert np.all(model.params.consequents[:, 0, 0] < 1.5)
    line = fit_stages(result, model.provenance["fit"], "simulation", "validation records")
    assert line.endswith("kept iteration 7, the last (the validation records picked iteration "
                         "1, whose free run runs away on train)")


def test_the_pick_stays_when_the_last_iterate_runs_away_too(picks_a_runaway):
    picks_a_runaway["last_runs_away"] = True
    model, result = train([record("val", 1)])
    assert result.best_iter == 1
    assert model.provenance["fit"]["rejected_pick"] is None
    assert model.metrics["training"][0]["diverged"]  # and said so, as for any model


def test_without_validation_records_nothing_is_rejected(picks_a_runaway):
    model, result = train([])
    assert result.best_iter == 1
    assert model.provenance["fit"]["rejected_pick"] is None
    assert model.metrics["training"][0]["diverged"]


def test_last_iterate_is_the_pick_of_the_training_cost():
    """Without validation records the lowest training cost picks: the last accepted iterate."""
    _, result = train([])
    assert result.last_params is not None and result.last_iter == result.best_iter > 0
    np.testing.assert_array_equal(result.last_params.consequents, result.params.consequents)
    for a, b in zip(result.last_params.centers, result.params.centers, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(("best", "said"), [(0, True), (2, False)])
def test_a_kept_one_step_solution_is_named_as_such(best, said):
    _, result = train([])
    fit = {"sim_n_iter": 2, "kept_arx": False, "rejected_pick": None}
    line = fit_stages(dataclasses.replace(result, best_iter=best), fit, "simulation",
                      "validation records")
    assert f"kept iteration {best}" in line
    assert line.endswith("(the one-step fit's solution: no free-run iterate ran freer on the "
                         "validation records)") == said
