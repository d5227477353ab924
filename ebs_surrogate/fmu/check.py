"""Check an exported FMU against the Python model: fmpy validation and output identity."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import FmuError
from ..narx import NarxModel
from ..regressors import free_run

__all__ = ["validate", "step_fmu", "compare_with_model"]


def validate(path: str | Path) -> list[str]:
    """Problems :func:`fmpy.validation.validate_fmu` finds (an empty list means valid)."""
    from fmpy.validation import validate_fmu

    return [str(p) for p in validate_fmu(str(path))]


def step_fmu(path: str | Path, model: NarxModel, dataset: Dataset) -> np.ndarray:
    """Drive a surrogate FMU with the inputs of ``dataset`` through fmpy's ``FMU2Slave``.

    The FMU starts from the dataset's first output samples (its ``<output>_initial``
    parameters), like ``ebs-surrogate predict``, and is stepped once per sample.

    Returns
    -------
    ndarray of shape (n_samples, n_outputs)
        Outputs read after each step (row 0: before the first step).
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    refs = {v.name: v.valueReference for v in md.modelVariables}
    st = model.structure
    missing = [n for n in (*st.inputs, *st.outputs) if n not in refs]
    if missing:
        raise FmuError(f"{path}: FMU lacks variable(s) {', '.join(missing)}")
    if md.coSimulation is None:
        raise FmuError(f"{path}: not a co-simulation FMU")
    unzip = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="check")
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        init = [f"{o}_initial" for o in st.outputs]
        if all(n in refs for n in init):
            fmu.setReal([refs[n] for n in init], [float(dataset[o][0]) for o in st.outputs])
        fmu.exitInitializationMode()
        u_refs = [refs[n] for n in st.inputs]
        y_refs = [refs[n] for n in st.outputs]
        U = dataset.matrix(st.inputs)
        ts = model.sample_time
        Y = np.empty((dataset.n_samples, len(st.outputs)))
        Y[0] = fmu.getReal(y_refs)
        for k in range(1, dataset.n_samples):
            fmu.setReal(u_refs, [float(v) for v in U[k - 1]])
            fmu.doStep(currentCommunicationPoint=(k - 1) * ts, communicationStepSize=ts)
            Y[k] = fmu.getReal(y_refs)
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    return Y


def compare_with_model(path: str | Path, model: NarxModel, dataset: Dataset) -> dict[str, Any]:
    """Largest relative difference between the FMU's and the Python free run over ``dataset``.

    Returns
    -------
    dict
        ``max_rel_diff`` (max |fmu - python| divided by the output's peak |python| value),
        ``max_abs_diff``, ``n_samples``.
    """
    Y_fmu = step_fmu(path, model, dataset)
    Y_py, _ = free_run(model, dataset)
    diff = np.abs(Y_fmu - Y_py)
    scale = np.maximum(np.max(np.abs(Y_py), axis=0), 1e-300)
    return {
        "data": dataset.name,
        "n_samples": dataset.n_samples,
        "max_abs_diff": float(diff.max()),
        "max_rel_diff": float((diff / scale).max()),
    }
