"""FMI slave class running a CANFIS/NARX surrogate model file (shipped in an FMU's runtime).

In an FMU this module is ``resources/ebs_runtime_<hash>/surrogate_slave.py``, next to the
package's own runtime modules (``fmu.export.RUNTIME_MODULES``: ``canfis.py``, ``structure.py``,
the model document's ``doc_fields.py``, ``params_dict.py`` and ``document.py``, ``model.py``,
``narx.py``) and the shared ``slave_base.py``; the content-hashed package name keeps FMUs built
from different code apart in one process.  The entry script (``ebs_surrogate_slave.py``) subclasses
:class:`SurrogateSlave`.  Files are read through ``self.resources``: ``ebs_fmu.json``
(identifier, model file name) and the model file.

The FMI call rules (sample clock, refused steps, accessor checks, FMU state) are those of
:class:`slave_base.GuardedSlave`.  This class adds the model: every sample it calls
``narx.FreeRun.step`` with the held inputs.  A step whose outputs would end non-finite or
beyond ``narx.RUNAWAY_SPANS`` training-range widths of a fed-back output is discarded (outputs
unchanged) and the instance is marked failed: further steps are refused until ``fmi2Reset`` or
``fmi2SetFMUstate`` with an earlier state (saving the free run before every step would cost
more than the rest of the step).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import sys
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from .slave_base import GuardedSlave

# The package's own runtime modules (narx.py and what it imports) sit next to this file.
narx: Any = importlib.import_module(f"{__package__}.narx")


def _drop_duplicate_path(entry: str) -> None:
    """The binary prepends ``resources`` to ``sys.path`` per instance; keep only one copy."""
    while sys.path.count(entry) > 1:
        sys.path.remove(entry)


class SurrogateSlave(GuardedSlave):
    """FMI 2.0 co-simulation slave of a surrogate model file (subclassed by the entry script)."""

    author = "ebs-surrogate"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        resources = Path(str(self.resources))
        _drop_duplicate_path(str(self.resources))
        config = json.loads((resources / "ebs_fmu.json").read_text(encoding="utf-8"))
        raw = (resources / config["model"]).read_bytes()
        model = narx.NarxModel.from_document(json.loads(raw.decode("utf-8")))
        st = model.structure
        ts = float(model.sample_time)
        self.modelName = config["model_identifier"]
        self.description = config.get("description") or None
        self.version = config.get("version") or None
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=ts)
        self._identity = (f"{config['model_identifier']}/{__package__}/"
                          f"{hashlib.sha256(raw).hexdigest()[:16]}")

        self._model = model
        self._ts = ts
        self._in_names = list(st.inputs)
        self._out_names = list(st.outputs)
        self._excursion = False

        # Real variables first (value reference == index into self._vals).
        self._in_vrs = [
            self._add_variable(name, float, "input", model.input_start(name),
                               "input, held over each sample interval")
            for name in st.inputs
        ]
        self._out_vrs = [
            self._add_variable(name, float, "output", float(y0))
            for name, y0 in zip(st.outputs, model.initial_outputs, strict=True)
        ]
        self._ext_vr = self._add_variable(
            "extrapolating", bool, "output", False,
            "a regressor left the training range (or the free-run guard acted) during the "
            "last step")
        self._clamp_vr = self._add_variable(
            "clamp_inputs", bool, "parameter", False,
            "clamp regressors to the training range (else extrapolate)")
        self._init_vrs = [
            self._add_variable(f"{name}_initial", float, "parameter", float(y0),
                               f"output {name} before the first sample")
            for name, y0 in zip(st.outputs, model.initial_outputs, strict=True)
        ]
        self._bounds = [model.runaway_bounds(name) for name in st.outputs]
        self._run = narx.FreeRun(model, clamp=False)

    # -- hooks of GuardedSlave ------------------------------------------------------------------

    def _on_parameters_set(self) -> None:
        vals = self._vals
        for vo, vi in zip(self._out_vrs, self._init_vrs, strict=True):
            vals[vo] = vals[vi]  # before the first step the outputs follow `*_initial`

    def _on_initialized(self) -> None:
        vals = self._vals
        y0 = [vals[vi] for vi in self._init_vrs]
        bad = [n for n, v in zip(self._out_names, y0, strict=True) if not math.isfinite(v)]
        if bad:
            self.log(f"{bad[0]}_initial is not finite; using the model's initial outputs",
                     Fmi2Status.error)
            y0 = [float(v) for v in self._model.initial_outputs]
        self._run.clamp = bool(vals[self._clamp_vr])
        self._run.reset(y0)
        for vo, v in zip(self._out_vrs, y0, strict=True):
            vals[vo] = v

    def _advance(self, n: int, t: float, first: list[float] | None) -> bool:
        vals = self._vals
        u = [vals[vr] for vr in self._in_vrs]
        for v in u:
            if v - v != 0.0:  # NaN or inf: refuse before touching the state
                return self._check_finite(t, self._in_names, self._in_vrs, "input")
        run = self._run
        step = run.step_values
        any_ext = False
        for i in range(n):
            ui = first if i == 0 and first is not None else u
            y = step(ui)
            if run.extrapolating:
                any_ext = True
                if not self._excursion:  # one warning per excursion
                    self._excursion = True
                    self._warn_excursion(t, ui)
            elif self._excursion:
                self._excursion = False
        for v, (lo, hi) in zip(y, self._bounds):  # noqa: B905 - one bound per output
            if not lo <= v <= hi:  # also False for NaN
                return self._diverged(t, y)
        for vo, v in zip(self._out_vrs, y):  # noqa: B905
            vals[vo] = v
        vals[self._ext_vr] = any_ext
        return True

    def _diverged(self, t: float, y: list[float]) -> bool:
        for name, v, (lo, hi) in zip(self._out_names, y, self._bounds, strict=True):
            if not lo <= v <= hi:
                what = "not finite" if not math.isfinite(v) else "runaway"
                return self._fail(t, f"output `{name}` would be {v!r} ({what})")
        return self._fail(t, "outputs out of bounds")

    def _warn_excursion(self, t: float, u: list[float]) -> None:
        m = self._model
        parts: dict[str, str] = {}  # each input once, with the first term range it leaves
        for j, term in enumerate(m.structure.terms):
            if term.signal in self._in_names and not term.plus and term.signal not in parts:
                v = float(u[self._in_names.index(term.signal)])
                if not m.lower[j] <= v <= m.upper[j]:
                    parts[term.signal] = (f"{term.signal}={v:g} (range [{m.lower[j]:g}, "
                                          f"{m.upper[j]:g}])")
        what = ", ".join(parts.values()) or "regressors"
        action = "clamped" if self._run.clamp else "extrapolating"
        self.log(f"t={t:g}: {what} outside the training range; {action}", Fmi2Status.warning)

    def _payload(self) -> dict[str, Any]:
        return {
            "run": [float(v) for v in self._run.get_state()],
            "clamp": bool(self._run.clamp),
            "excursion": self._excursion,
        }

    def _load_payload(self, payload: dict[str, Any]) -> None:
        run_state = [float(v) for v in payload["run"]]
        clamp, excursion = bool(payload["clamp"]), bool(payload["excursion"])
        self._run.set_state(run_state)  # checks the size before changing anything
        self._run.clamp = clamp
        self._excursion = excursion
