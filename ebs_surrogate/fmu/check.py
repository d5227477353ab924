"""Check an exported FMU against the Python model: fmpy validation and output identity."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import FmuError
from ..identification.freerun import free_run
from ..runtime.narx import NarxModel
from .host import CoSimFmu, FmuCallError, Port

__all__ = ["validate", "step_fmu", "compare_with_model"]


def validate(path: str | Path) -> list[str]:
    """Problems :func:`fmpy.validation.validate_fmu` finds (an empty list means valid)."""
    from fmpy.validation import validate_fmu

    return [str(p) for p in validate_fmu(str(path))]


def step_fmu(path: str | Path, model: NarxModel, dataset: Dataset) -> np.ndarray:
    """Drive a surrogate FMU with the inputs of ``dataset`` through fmpy's ``FMU2Slave``.

    The FMU is hosted by :class:`ebs_surrogate.fmu.host.CoSimFmu` (values as the FMU declares
    them, no unit conversion).  It starts from the dataset's first output samples (its
    ``<output>_initial`` parameters), like ``ebs-surrogate predict --start initial``, and is
    stepped once per sample.

    Returns
    -------
    ndarray of shape (n_samples, n_outputs)
        Outputs read after each step (row 0: before the first step).

    Raises
    ------
    FmuError
        If the FMU cannot be hosted, lacks a variable of the model or fails a call.
    """
    st = model.structure
    ports = [Port(n, "input", None) for n in st.inputs]
    ports += [Port(n, "output", None) for n in st.outputs]
    host = CoSimFmu(path, ports, {}, what=str(path), instance_name="check")
    try:
        refs = {v.name: v.valueReference for v in host.model_description.modelVariables}
        init = [f"{o}_initial" for o in st.outputs]
        start = ({refs[n]: float(dataset[o][0]) for n, o in zip(init, st.outputs, strict=True)}
                 if all(n in refs for n in init) else None)
        host.initialise(start)
        calls = host.real_calls(list(st.inputs), list(st.outputs))
        U = dataset.matrix(st.inputs)
        ts = model.sample_time
        n_out = len(st.outputs)
        Y = np.empty((dataset.n_samples, n_out))
        u = calls.u
        try:
            Y[0] = calls.get_outputs()[:n_out]
            for k in range(1, dataset.n_samples):
                for i, v in enumerate(U[k - 1].tolist()):
                    u[i] = v
                calls.set_inputs()
                calls.do_step((k - 1) * ts, ts)
                Y[k] = calls.get_outputs()[:n_out]
        except FmuCallError as exc:
            raise FmuError(f"{path}: {exc}") from None
    finally:
        host.close()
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
    st = model.structure
    # The FMU starts as `predict --start initial` does: the first output samples held.
    y0 = dataset.matrix(st.outputs)[0] if all(s in dataset for s in st.outputs) else None
    Y_py, _ = free_run(model, dataset, y0=y0)
    diff = np.abs(Y_fmu - Y_py)
    scale = np.maximum(np.max(np.abs(Y_py), axis=0), 1e-300)
    return {
        "data": dataset.name,
        "n_samples": dataset.n_samples,
        "max_abs_diff": float(diff.max()),
        "max_rel_diff": float((diff / scale).max()),
    }
