"""The free-run stage pulls the rules towards the linear output-error model, not the ARX.

On records with output noise the equation-error ARX is biased; pulled towards it (GCV's weight
4e3 on the linear two masses of ``benchmarks/systems_more.py``), the simulation focus kept the
free run at 28 % on the test record, against 22 % for the ARX and 93 % for a plain linear
output-error fit.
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


def test_the_noisy_linear_two_masses_are_fitted_for_the_free_run():
    system = SYSTEMS["two_mass_linear"]
    train, _, test = make_records("two_mass_linear", seed=0)
    st = make_structure(system.inputs, system.outputs, (1, 2), (1, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, result = train_model([train], st, TrainingSettings(n_mfs=default_mfs(st)),
                                    name="two_mass")
    rep = evaluate_model(model, test)
    assert result.ridge > 100  # the strong pull GCV chooses on these records
    for out in system.outputs:
        fit, arx = rep["outputs"][out]["fit_percent"], rep["arx"]["outputs"][out]["fit_percent"]
        assert fit > arx + 40, (out, fit, arx)  # 87.0 / 81.5 % against 21.8 / 22.0 %
    assert not rep["diverged"]
