"""The shrinkage of the simulation focus is chosen on both sides of GCV's weight.

On a noisy record GCV can pull every rule to the ARX, which noise biases: on the simulated
Bouc-Wen oscillator of ``benchmarks/systems_more.py`` (seed 0, lags 1 and 2) GCV chose 9.4e3,
and the rule, which tried only larger weights, kept 1e4: 48 % free-run fit on the test record.
A smaller weight, which the blocked cross-validation of the training record prefers by more
than one standard error, gives about 80 %.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from systems import SYSTEMS, make_records  # noqa: E402

from ebs_surrogate.identification.evaluation import evaluate_model  # noqa: E402
from ebs_surrogate.identification.identify import TrainingSettings, train_model  # noqa: E402
from ebs_surrogate.identification.regressors import default_mfs, make_structure  # noqa: E402

pytestmark = pytest.mark.slow


def _fit(ridge: float | str) -> tuple[float, float]:
    """Test-record free-run fit % and the weight used, simulation focus."""
    system = SYSTEMS["bouc_wen"]
    train, _, test = make_records("bouc_wen", seed=0)
    st = make_structure(system.inputs, system.outputs, (1, 2), (1, 2))
    settings = TrainingSettings(n_mfs=default_mfs(st), focus="simulation", ridge=ridge)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, result = train_model([train], st, settings, name="bw")
    rep = evaluate_model(model, test)
    return rep["outputs"]["y"]["fit_percent"], float(result.ridge)


def test_a_weight_below_gcvs_is_chosen_when_the_free_run_says_so():
    fit_gcv, lam_gcv = _fit("gcv")
    fit_auto, lam_auto = _fit("auto")
    assert lam_auto < lam_gcv / 100, (lam_auto, lam_gcv)
    assert fit_auto > fit_gcv + 15, (fit_auto, fit_gcv)


def test_a_smaller_weight_whose_model_runs_away_gives_way_to_gcvs():
    """The cascaded tanks (half-length records, windows of 150): the choice below GCV's weight
    (1e-6 under 0.35) gives a model whose free run without the guard runs away on its own
    training record; the fit is made again with GCV's weight and the larger ones, the model
    file says so, and the model kept does not diverge on the test record."""
    system = SYSTEMS["cascaded_tanks"]
    train, _, test = make_records("cascaded_tanks", seed=0, scale=0.5)
    st = make_structure(system.inputs, system.outputs, (1, 2), (1, 2))
    settings = TrainingSettings(n_mfs=default_mfs(st), focus="simulation", window=150)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, result = train_model([train], st, settings, name="ct")
    less = model.provenance["fit"]["less_shrinkage_ran_away"]
    assert less["chosen"] < less["gcv"] and less["runs_away_on"] == [train.name]
    assert less["kept"] == float(result.ridge) >= less["gcv"]
    assert not evaluate_model(model, test)["diverged"]
    assert not evaluate_model(model, train)["diverged"]
