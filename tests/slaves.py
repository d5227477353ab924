"""Small pythonfmu FMUs for the closed-loop tests: built from source text, units patched in."""

from __future__ import annotations

import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"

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
