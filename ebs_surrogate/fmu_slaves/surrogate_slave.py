"""FMI slave class running a CANFIS/NARX surrogate model file (shipped in an FMU's runtime).

In an FMU this module is ``resources/ebs_runtime_<hash>/surrogate_slave.py``, next to the
package's own ``canfis.py`` and ``narx.py``; the content-hashed package name keeps FMUs built from
different code apart in one process.  The entry script (``ebs_surrogate_slave.py``) subclasses
:class:`SurrogateSlave`.  Files are read through ``self.resources``: ``ebs_fmu.json`` (identifier,
model file name) and the model file.

Timing: the model is discrete with sample time ``Ts``.  ``do_step(t, h)`` advances over every
sample instant ``t0 + k Ts`` in ``(t, t + h]`` (tolerance ``1e-9 Ts``), holding the inputs; the
instant counter ``k`` is an integer so that long runs do not drift.  No Python exception leaves the
slave: errors are logged through the FMU logger and ``do_step`` returns False (``fmi2Discard``).
"""

from __future__ import annotations

import importlib
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

_TOL = 1e-9  # tolerance on sample instants, in samples

# The package's own narx.py (and canfis.py) sit next to this file in the runtime package.
narx: Any = importlib.import_module(f"{__package__}.narx")


def _drop_duplicate_path(entry: str) -> None:
    """The binary prepends ``resources`` to ``sys.path`` per instance; keep only one copy."""
    while sys.path.count(entry) > 1:
        sys.path.remove(entry)


class SurrogateSlave(Fmi2Slave):
    """FMI 2.0 co-simulation slave of a surrogate model file (subclassed by the entry script)."""

    author = "ebs-surrogate"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        resources = Path(str(self.resources))
        _drop_duplicate_path(str(self.resources))
        config = json.loads((resources / "ebs_fmu.json").read_text(encoding="utf-8"))
        doc = json.loads((resources / config["model"]).read_text(encoding="utf-8"))
        model = narx.NarxModel.from_document(doc)
        st = model.structure
        ts = float(model.sample_time)
        self.modelName = config["model_identifier"]
        self.description = config.get("description") or None
        self.version = config.get("version") or None
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=ts)

        self._model = model
        self._ts = ts
        self._t0 = 0.0
        self._k = 0  # sample instants advanced since t0
        self._in_names = list(st.inputs)
        self._out_names = list(st.outputs)
        self._reals: list[float] = []
        self._settable: set[int] = set()
        self.extrapolating = False
        self.clamp_inputs = False
        self._excursion = False

        # Real variables: value reference == index into self._reals.
        self._in_vrs = [
            self._add_real(name, Fmi2Causality.input, _input_start(model, name), settable=True)
            for name in st.inputs
        ]
        self._out_vrs = [
            self._add_real(name, Fmi2Causality.output, float(y0))
            for name, y0 in zip(st.outputs, model.initial_outputs, strict=True)
        ]
        self.register_variable(
            Boolean(
                "extrapolating",
                causality=Fmi2Causality.output,
                variability=Fmi2Variability.discrete,
                initial=Fmi2Initial.exact,
                description="a regressor left the training range during the last step",
            )
        )
        self._reals.append(0.0)
        self.register_variable(
            Boolean(
                "clamp_inputs",
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description="clamp regressors to the training range (else extrapolate)",
            )
        )
        self._reals.append(0.0)
        self._init_vrs = [
            self._add_real(
                f"{name}_initial", Fmi2Causality.parameter, float(y0), settable=True
            )
            for name, y0 in zip(st.outputs, model.initial_outputs, strict=True)
        ]
        self._run = narx.FreeRun(model, clamp=False)
        self._u = np.zeros(len(self._in_vrs))  # input buffer reused by every sample

    # -- variables --------------------------------------------------------------------------

    def _add_real(
        self, name: str, causality: Fmi2Causality, value: float, *, settable: bool = False
    ) -> int:
        vr = len(self.vars)
        self._reals.append(float(value))
        if causality == Fmi2Causality.output:
            var = Real(
                name,
                causality=causality,
                variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.calculated,
                getter=lambda: self._reals[vr],
            )
        elif causality == Fmi2Causality.input:
            var = Real(
                name,
                causality=causality,
                variability=Fmi2Variability.continuous,
                getter=lambda: self._reals[vr],
                setter=lambda v: self._reals.__setitem__(vr, float(v)),
                description="input, held over each sample interval",
            )
        else:
            var = Real(
                name,
                causality=causality,
                variability=Fmi2Variability.fixed,
                initial=Fmi2Initial.exact,
                getter=lambda: self._reals[vr],
                setter=lambda v: self._reals.__setitem__(vr, float(v)),
                description=f"output {name.removesuffix('_initial')} before the first sample",
            )
        self.register_variable(var)
        if settable:
            self._settable.add(vr)
        return vr

    def get_real(self, vrs: list[int]) -> list[float]:
        r = self._reals
        try:
            return [r[vr] for vr in vrs]
        except Exception as exc:  # never raise into the binary (would be fmi2Fatal)
            self.log(f"get_real({vrs}): {exc!r}", Fmi2Status.error)
            return [0.0] * len(vrs)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        r = self._reals
        settable = self._settable
        for vr, value in zip(vrs, values, strict=False):
            if vr in settable:
                r[vr] = value
            else:
                self.log(f"set_real: value reference {vr} is not an input or parameter",
                         Fmi2Status.error)
        if not self._started():
            # Before the first step the outputs follow their initial-value parameters.
            for vo, vi in zip(self._out_vrs, self._init_vrs, strict=True):
                r[vo] = r[vi]

    def _started(self) -> bool:
        return self._k > 0

    # -- FMI calls ----------------------------------------------------------------------------

    def setup_experiment(self, start_time: float, *args: Any) -> None:
        try:
            self._t0 = float(start_time)
        except Exception as exc:
            self.log(f"setup_experiment: {exc!r}", Fmi2Status.error)

    def exit_initialization_mode(self) -> None:
        try:
            r = self._reals
            y0 = [r[vi] for vi in self._init_vrs]
            bad = [n for n, v in zip(self._out_names, y0, strict=True) if not math.isfinite(v)]
            if bad:
                self.log(f"{bad[0]}_initial is not finite; using the model's initial outputs",
                         Fmi2Status.error)
                y0 = [float(v) for v in self._model.initial_outputs]
            self._run.clamp = bool(self.clamp_inputs)
            self._run.reset(y0)
            for vo, v in zip(self._out_vrs, y0, strict=True):
                r[vo] = v
        except Exception as exc:
            self.log(f"exit_initialization_mode: {exc!r}", Fmi2Status.error)

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            r = self._reals
            u = self._u
            for i, vr in enumerate(self._in_vrs):
                v = r[vr]
                if not math.isfinite(v):
                    self.log(
                        f"input `{self._in_names[i]}` is {v} at t={current_time}; "
                        "step discarded, outputs unchanged",
                        Fmi2Status.error,
                    )
                    return False
                u[i] = v
            target = math.floor((current_time + step_size - self._t0) / self._ts + _TOL)
            n = target - self._k
            if n <= 0:
                return True
            run = self._run
            step = run.step
            any_ext = False
            for _ in range(n):
                step(u)
                if run.extrapolating:
                    any_ext = True
                    if not self._excursion:
                        self._excursion = True
                        self._warn_excursion(current_time)
                elif self._excursion:
                    self._excursion = False
            self._k = target
            y = run.outputs.tolist()
            for vo, v in zip(self._out_vrs, y, strict=True):
                r[vo] = v
            self.extrapolating = any_ext
            return True
        except Exception as exc:
            self.log(f"do_step(t={current_time}, h={step_size}): {exc!r}", Fmi2Status.error)
            return False

    def _warn_excursion(self, t: float) -> None:
        m = self._model
        parts = []
        for j, term in enumerate(m.structure.terms):
            if term.signal in self._in_names:
                v = float(self._u[self._in_names.index(term.signal)])
                if not m.lower[j] <= v <= m.upper[j]:
                    parts.append(f"{term.signal}={v:g} (range [{m.lower[j]:g}, {m.upper[j]:g}])")
        what = ", ".join(dict.fromkeys(parts)) or "fed-back outputs"
        action = "clamped" if self._run.clamp else "extrapolating"
        self.log(f"t={t:g}: {what} outside the training range; {action}", Fmi2Status.warning)

    # -- FMU state (deep copies of plain Python values; JSON-serialisable) ----------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            return {
                "k": self._k,
                "t0": self._t0,
                "reals": list(self._reals),
                "run": self._run.get_state(),
                "clamp": bool(self._run.clamp),
                "clamp_inputs": bool(self.clamp_inputs),
                "extrapolating": bool(self.extrapolating),
                "excursion": self._excursion,
            }
        except Exception as exc:
            self.log(f"get FMU state: {exc!r}", Fmi2Status.error)
            return {}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        try:
            reals = [float(v) for v in state["reals"]]
            if len(reals) != len(self._reals):
                raise ValueError(f"state has {len(reals)} reals, expected {len(self._reals)}")
            self._run.set_state(state["run"])
            self._run.clamp = bool(state["clamp"])
            self._reals = reals
            self._k = int(state["k"])
            self._t0 = float(state["t0"])
            self.clamp_inputs = bool(state["clamp_inputs"])
            self.extrapolating = bool(state["extrapolating"])
            self._excursion = bool(state["excursion"])
        except Exception as exc:
            self.log(f"set FMU state: {exc!r}", Fmi2Status.error)


def _input_start(model: Any, name: str) -> float:
    """Start value of an input: 0 if inside the training range of its terms, else the lower end."""
    lows = [model.lower[j] for j, t in enumerate(model.structure.terms) if t.signal == name]
    highs = [model.upper[j] for j, t in enumerate(model.structure.terms) if t.signal == name]
    if not lows or min(lows) <= 0.0 <= max(highs):
        return 0.0
    return float(min(lows))
