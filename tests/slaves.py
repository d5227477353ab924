"""Small pythonfmu FMUs for the closed-loop and conformance tests: built from source text, units
patched in; and how the conformance command's errors start."""

from __future__ import annotations

import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"

#: How the conformance command's errors start.
CONF_ERROR = "ebs-surrogate conformance: error:"

#: The physics plant behind SI-unit variables with other names (x_cmd m, p_sys Pa, v_disp m3).
SI_PLANT = '''
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        from ebs_surrogate.plant import ActuatorPlant

        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=0.001)
        self.x_cmd = 0.0
        self.p_sys = 0.0
        self.v_disp = 0.0
        self.register_variable(Real("x_cmd", causality=Fmi2Causality.input))
        self.register_variable(Real("p_sys", causality=Fmi2Causality.output))
        self.register_variable(Real("v_disp", causality=Fmi2Causality.output))
        self._plant = ActuatorPlant()
        self._plant.reset()
        self._read()

    def _read(self):
        out = self._plant.outputs()
        self.p_sys = float(out["actuator_pressure"]) * 1e5
        self.v_disp = float(out["actuator_volume"]) / 1e6

    def do_step(self, current_time, step_size):
        for _ in range(max(1, round(step_size / 0.001))):
            self._plant.step(self.x_cmd * 1e3, sample_time=0.001)
        self._read()
        return True
'''

#: A controller (``{n_out}`` 1: a P law) or plant FMU (2: a first-order lag) that does
#: ``{init_event}`` when its initialisation ends and ``{init_when}`` holds (``inits`` counts
#: them, over every instance of the process) and ``{step_event}`` in a step when
#: ``{step_when}`` holds: raise, sleep, loop.
ROLE_SLAVE = '''
import time

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    inits = 0

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=0.001)
        names = ({names})
        for name in names:
            setattr(self, name, 0.0)
        for name in names[:-{n_out}]:
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in names[-{n_out}:]:
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        type(self).inits += 1
        if {init_when}:
            {init_event}

    def do_step(self, current_time, step_size):
        if {step_when}:
            {step_event}
        if {n_out} == 1:  # the controller: a P law
            self.plunger_cmd = 0.05 * (self.pressure_demand - self.actuator_pressure)
        else:  # the plant: a first-order lag
            self.actuator_pressure += step_size / 0.01 * (8.0 * self.plunger_cmd
                                                          - self.actuator_pressure)
            self.actuator_volume = 0.38 * self.plunger_cmd
        return True
'''
#: The variables of each role of :data:`ROLE_SLAVE`, inputs first.
ROLE_NAMES = {"controller": '"pressure_demand", "actuator_pressure", "plunger_cmd"',
              "plant": '"plunger_cmd", "actuator_pressure", "actuator_volume"'}


def role_fmu(role: str, dest: Path, *, init_when: str = "False", init_event: str = "pass",
             step_when: str = "False", step_event: str = "pass") -> Path:
    """A :data:`ROLE_SLAVE` FMU of ``role`` (``controller`` or ``plant``) in ``dest``."""
    cls = f"{role.capitalize()}Slave"
    return build_fmu(ROLE_SLAVE, dest, cls=cls, names=ROLE_NAMES[role],
                     n_out=1 if role == "controller" else 2, init_when=init_when,
                     init_event=init_event, step_when=step_when, step_event=step_event)


def build_fmu(source: str | Path, dest: Path, *, cls: str | None = None, **fields: object
              ) -> Path:
    """Build a pythonfmu FMU from a script file or source text (``{cls}``, ``fields`` filled in)."""
    from pythonfmu import FmuBuilder

    if isinstance(source, Path):
        script = source
    else:
        assert cls is not None
        script = dest / f"{cls.lower()}.py"
        script.write_text(textwrap.dedent(source.format(cls=cls, **fields)), encoding="utf-8")
    path_before, modules_before = list(sys.path), set(sys.modules)
    try:
        return Path(FmuBuilder.build_FMU(script, dest=dest))
    finally:
        sys.path[:] = path_before
        for name in set(sys.modules) - modules_before:
            if name == script.stem:
                del sys.modules[name]


def set_units(fmu: Path, units: Mapping[str, str]) -> Path:
    """Rewrite ``modelDescription.xml`` in place: ``unit`` attributes and ``UnitDefinitions``."""
    with zipfile.ZipFile(fmu) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    root = ET.fromstring(members["modelDescription.xml"])
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        if real is not None and sv.get("name") in units:
            real.set("unit", units[sv.get("name", "")])
    defs = ET.Element("UnitDefinitions")
    for unit in sorted(set(units.values())):
        ET.SubElement(defs, "Unit", name=unit)
    pos = next(i + 1 for i, c in enumerate(root) if c.tag == "CoSimulation")
    root.insert(pos, defs)
    members["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return fmu
