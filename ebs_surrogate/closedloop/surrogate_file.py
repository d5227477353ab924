"""What the model file inside an ebs-surrogate plant FMU says about the plant.

Both runtimes ship the model a surrogate FMU was exported from as ``resources/model.json``.
Read from there: its output limits, and the highest pressure of its training data, which
``fidelity``, ``closed-loop`` and ``test`` compare with a scenario's demand (above it the
surrogate answers from no data, even where its regressors stay inside their range).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..runtime.model import NarxModel
from .scenario_model import Scenario

__all__ = ["surrogate_model", "surrogate_limits", "surrogate_data_top", "beyond_data"]


def surrogate_model(fmu: str | Path) -> NarxModel | None:
    """The model an ebs-surrogate FMU was exported from (both runtimes ship the model file as
    ``resources/model.json``); ``None`` for an FMU without it (from another tool)."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(fmu) as zf:
            return NarxModel.from_document(json.loads(zf.read("resources/model.json")))
    except (OSError, KeyError, ValueError, RecursionError, zipfile.BadZipFile):
        return None


def surrogate_limits(fmu: str | Path | NarxModel | None) -> dict[str, tuple[float, float]]:
    """Output limits, by output name, of the model an ebs-surrogate FMU was exported from (a
    path, or its :func:`surrogate_model`); empty for an FMU without a model file, or a model
    without limits."""
    model = fmu if fmu is None or isinstance(fmu, NarxModel) else surrogate_model(fmu)
    return {} if model is None else model.limits_by_output()


def surrogate_data_top(fmu: str | Path | NarxModel | None,
                       output: str = "actuator_pressure") -> float | None:
    """The highest pressure of the training data of the model an ebs-surrogate FMU was exported
    from (a path, or its :func:`surrogate_model`; bar).

    Parameters
    ----------
    fmu : path-like, NarxModel or None
        The FMU or its model.
    output : str
        The model output that is the plant's pressure (the FMU variable ``--plant-map`` names).

    Returns
    -------
    float or None
        ``None`` for an FMU without a model file, or a model without that output or with it in
        a unit other than bar.
    """
    model = fmu if fmu is None or isinstance(fmu, NarxModel) else surrogate_model(fmu)
    if model is None or model.output_upper is None:
        return None
    outputs = list(model.structure.outputs)
    if output not in outputs or model.units.get(output, "bar").strip() not in ("", "bar"):
        return None
    top = float(np.asarray(model.output_upper)[outputs.index(output)])
    return top if np.isfinite(top) else None


def beyond_data(scenario: Scenario, top: float | None) -> bool:
    """Whether the scenario's demand goes above ``top`` (the surrogate's highest trained
    pressure): there the surrogate answers from no data, even where its regressors do not
    leave their range (it may stall below the demand)."""
    return top is not None and bool(np.max(scenario.reference_signal()) > top + 1e-9)
