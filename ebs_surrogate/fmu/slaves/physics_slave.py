"""FMI slave class running the physics actuator plant (shipped in the FMU's runtime package).

The plant ships with it: ``plant/actuator.py`` and ``plant/params.py`` (with the ``errors`` and
``units`` modules they import) sit in the same private package, so the host needs pythonfmu's
runtime and the standard library, not ebs-surrogate.  ``resources/ebs_fmu.json`` names the
signals, units, sample time and (optionally) the plant parameters.  The FMI call rules (sample
clock, refused steps, accessor checks, FMU state) are those of :class:`slave_base.GuardedSlave`:
``doStep(t, h)`` advances the plant by one fixed step ``Ts`` for every sample instant in
``(t, t + h]``, holding the input; a step that ends with a non-finite output is discarded and
the plant rolled back to the start of the step.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from .slave_base import GuardedSlave


def _make_plant(config: dict[str, Any]) -> Any:
    # the shipped plant, next to this file in the FMU's private package
    plant_class: Any = importlib.import_module(f"{__package__}.plant.actuator").ActuatorPlant
    spec = config.get("params")
    if spec is None:
        return plant_class()
    module_name, _, qualname = spec["class"].partition(":")
    # ".plant.params": the shipped copy; any other module comes from the host's Python
    cls: Any = importlib.import_module(module_name, __package__ if module_name[:1] == "." else None)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    values = spec["values"]
    params = cls.from_dict(values) if hasattr(cls, "from_dict") else cls(**values)
    return plant_class(params=params)


class PhysicsSlave(GuardedSlave):
    """FMI 2.0 co-simulation slave of the physics plant (subclassed by the entry script)."""

    author = "ebs-surrogate"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        entry = str(self.resources)
        import sys  # noqa: PLC0415

        while sys.path.count(entry) > 1:  # the binary prepends resources once per instance
            sys.path.remove(entry)
        raw = (Path(entry) / "ebs_fmu.json").read_bytes()
        config = json.loads(raw.decode("utf-8"))
        self.modelName = config["model_identifier"]
        self.description = config.get("description") or None
        self.version = config.get("version") or None
        self._ts = float(config["sample_time"])
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=self._ts)
        self._identity = (f"{config['model_identifier']}/{__package__}/"
                          f"{hashlib.sha256(raw).hexdigest()[:16]}")
        self._plant = _make_plant(config)
        self._plant.reset()
        self._in_names = list(config["inputs"])
        self._out_names = list(config["outputs"])
        units = config["units"]
        outputs = self._plant.outputs()
        self._in_vrs = [
            self._add_variable(name, float, "input", 0.0,
                               f"input [{units.get(name, '')}], held over each sample")
            for name in self._in_names
        ]
        self._out_vrs = [
            self._add_variable(name, float, "output", float(outputs[name]))
            for name in self._out_names
        ]
        self._add_variable("extrapolating", bool, "output", False,
                           "always false: the physics plant has no training range")

    def _advance(self, n: int, t: float, first: list[float] | None) -> bool:
        if not self._check_finite(t, self._in_names, self._in_vrs, "input"):
            return False
        vals = self._vals
        plant = self._plant
        saved = plant.get_state()
        u = vals[self._in_vrs[0]]
        step, ts = plant.step, self._ts
        for i in range(n):
            step(first[0] if i == 0 and first is not None else u, sample_time=ts)
        out = plant.outputs()
        y = [float(out[name]) for name in self._out_names]
        for name, v in zip(self._out_names, y, strict=True):
            if not math.isfinite(v):
                plant.set_state(saved)
                self.log(f"plant output `{name}` would be {v} after t={t!r}; step discarded, "
                         "state and outputs unchanged", Fmi2Status.discard)
                return False
        for vo, v in zip(self._out_vrs, y, strict=True):
            vals[vo] = v
        return True

    def _payload(self) -> dict[str, Any]:
        return {"plant": [float(v) for v in self._plant.get_state()]}

    def _load_payload(self, payload: dict[str, Any]) -> None:
        self._plant.set_state(tuple(float(v) for v in payload["plant"]))
