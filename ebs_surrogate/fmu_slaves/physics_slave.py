"""FMI slave class running the physics actuator plant (shipped in the FMU's runtime package).

Unlike the surrogate FMU, this one imports ``ebs_surrogate.plant`` from the Python environment
that loads it: the plant code is not copied into the FMU, so the host needs ebs-surrogate
installed.  ``resources/ebs_fmu.json`` names the signals, units, sample time and (optionally) the
plant parameters.  Timing and error handling follow the surrogate slave: ``do_step(t, h)``
advances the plant by one fixed step ``Ts`` for every sample instant in ``(t, t + h]``, holding
the input, and no Python exception leaves the slave.
"""

from __future__ import annotations

import importlib
import json
import math
from pathlib import Path
from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

_TOL = 1e-9  # tolerance on sample instants, in samples


def _make_plant(config: dict[str, Any]) -> Any:
    from ebs_surrogate.plant import ActuatorPlant  # noqa: PLC0415 - environment dependency

    spec = config.get("params")
    if spec is None:
        return ActuatorPlant()
    module_name, _, qualname = spec["class"].partition(":")
    cls: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    values = spec["values"]
    params = cls.from_dict(values) if hasattr(cls, "from_dict") else cls(**values)
    return ActuatorPlant(params=params)


class PhysicsSlave(Fmi2Slave):
    """FMI 2.0 co-simulation slave of the physics plant (subclassed by the entry script)."""

    author = "ebs-surrogate"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        entry = str(self.resources)
        import sys  # noqa: PLC0415

        while sys.path.count(entry) > 1:  # the binary prepends resources once per instance
            sys.path.remove(entry)
        config = json.loads((Path(entry) / "ebs_fmu.json").read_text(encoding="utf-8"))
        self.modelName = config["model_identifier"]
        self.description = config.get("description") or None
        self.version = config.get("version") or None
        self._ts = float(config["sample_time"])
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=self._ts)
        self._plant = _make_plant(config)
        self._plant.reset()
        self._t0 = 0.0
        self._k = 0
        self._in_names = list(config["inputs"])
        self._out_names = list(config["outputs"])
        units = config["units"]
        self._reals: list[float] = []
        self._in_vrs: list[int] = []
        self._out_vrs: list[int] = []
        outputs = self._plant.outputs()
        for name in self._in_names:
            vr = len(self.vars)
            self._reals.append(0.0)
            self._in_vrs.append(vr)
            self.register_variable(Real(
                name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                getter=lambda vr=vr: self._reals[vr],
                setter=lambda v, vr=vr: self._reals.__setitem__(vr, float(v)),
                description=f"input [{units.get(name, '')}], held over each sample",
            ))
        for name in self._out_names:
            vr = len(self.vars)
            self._reals.append(float(outputs[name]))
            self._out_vrs.append(vr)
            self.register_variable(Real(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.calculated, getter=lambda vr=vr: self._reals[vr],
            ))
        self.extrapolating = False
        self.register_variable(Boolean(
            "extrapolating", causality=Fmi2Causality.output,
            variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact,
            description="always false: the physics plant has no training range",
        ))
        self._reals.append(0.0)
        self._settable = set(self._in_vrs)
        self._u = [0.0] * len(self._in_vrs)

    def get_real(self, vrs: list[int]) -> list[float]:
        r = self._reals
        try:
            return [r[vr] for vr in vrs]
        except Exception as exc:  # never raise into the binary (would be fmi2Fatal)
            self.log(f"get_real({vrs}): {exc!r}", Fmi2Status.error)
            return [0.0] * len(vrs)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        r = self._reals
        for vr, value in zip(vrs, values, strict=False):
            if vr in self._settable:
                r[vr] = value
            else:
                self.log(f"set_real: value reference {vr} is not an input", Fmi2Status.error)

    def setup_experiment(self, start_time: float, *args: Any) -> None:
        try:
            self._t0 = float(start_time)
        except Exception as exc:
            self.log(f"setup_experiment: {exc!r}", Fmi2Status.error)

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            r = self._reals
            for i, vr in enumerate(self._in_vrs):
                if not math.isfinite(r[vr]):
                    self.log(
                        f"input `{self._in_names[i]}` is {r[vr]} at t={current_time}; "
                        "step discarded, outputs unchanged",
                        Fmi2Status.error,
                    )
                    return False
            target = math.floor((current_time + step_size - self._t0) / self._ts + _TOL)
            n = target - self._k
            if n <= 0:
                return True
            u = r[self._in_vrs[0]]
            step, ts = self._plant.step, self._ts
            for _ in range(n):
                step(u, dt_s=ts)
            self._k = target
            out = self._plant.outputs()
            for vo, name in zip(self._out_vrs, self._out_names, strict=True):
                v = float(out[name])
                if not math.isfinite(v):
                    raise FloatingPointError(f"plant output `{name}` is {v}")
                r[vo] = v
            return True
        except Exception as exc:
            self.log(f"do_step(t={current_time}, h={step_size}): {exc!r}", Fmi2Status.error)
            return False

    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            return {
                "k": self._k,
                "t0": self._t0,
                "reals": list(self._reals),
                "plant": [float(v) for v in self._plant.get_state()],
            }
        except Exception as exc:
            self.log(f"get FMU state: {exc!r}", Fmi2Status.error)
            return {}

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        try:
            reals = [float(v) for v in state["reals"]]
            if len(reals) != len(self._reals):
                raise ValueError(f"state has {len(reals)} reals, expected {len(self._reals)}")
            self._plant.set_state(tuple(float(v) for v in state["plant"]))
            self._reals = reals
            self._k = int(state["k"])
            self._t0 = float(state["t0"])
        except Exception as exc:
            self.log(f"set FMU state: {exc!r}", Fmi2Status.error)
