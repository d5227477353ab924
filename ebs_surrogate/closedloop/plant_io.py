"""The plant under test, from ``plant`` (an FMU, ``physics`` or a plant file) and ``plant_map``.

On the command line these are ``--plant`` and ``--plant-map``; messages name the arguments
(``plant x.fmu: ...``) and the command line shows the flags.

* ``physics`` -- the reference physics plant, built as an FMU into a temporary directory;
* an **FMU** -- any FMI 2.0 co-simulation FMU with a Real input for the plunger command and Real
  outputs for the system pressure and the displaced volume; the variables are found by name
  (roles ``plunger_cmd``, ``actuator_pressure``, ``actuator_volume``, each defaulting to its own
  name; ``plant_map="plunger_cmd=x_cmd,actuator_pressure=p_sys,actuator_volume=v_disp"``), and
  their units, read from the model description, are converted exactly to mm, bar and cm3
  (:mod:`ebs_surrogate.units`; an FMU without a unit is taken to use the harness unit);
* a **plant file** (TOML) -- ``fmu = "plant.fmu"`` (relative to the file) and an optional
  ``[map]`` table with the same roles (``plant_map`` overrides single entries).

:func:`open_plant` checks everything at once and returns a :class:`PlantSource`: the FMU is
instantiated once per sample time and re-initialised (``fmi2Reset``) for every run.
"""

from __future__ import annotations

import contextlib
import functools
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

from ..errors import EbsError, FmuError, naming_argument
from ..fileio import TEMPORARY_DIRS, read_toml
from ..fmu.host import parse_map
from ..units import SAMPLE_TIME
from .harness import INPUT, OUTPUTS, FmuPlant

__all__ = ["PlantSource", "open_plant", "build_physics_fmu", "plant_file", "PLANT_ROLES"]

#: Roles of a plant FMU's variables (each defaults to its own name).
PLANT_ROLES: dict[str, str] = {name: name for name in (INPUT, *OUTPUTS)}


@contextlib.contextmanager
def build_physics_fmu() -> Iterator[Path]:
    """Build the physics plant FMU into a temporary directory; yield its path."""
    from ..fmu.export import export_physics_fmu

    with tempfile.TemporaryDirectory(prefix="ebs-physics-") as tmp:
        TEMPORARY_DIRS.add(tmp)
        try:
            try:
                path = export_physics_fmu(Path(tmp) / "ActuatorPhysics.fmu")
            except EbsError:
                raise
            except Exception as exc:  # the exporter may surface pythonfmu/build errors
                raise FmuError(f"cannot build the physics plant FMU: {exc}") from None
            yield Path(path)
        finally:
            TEMPORARY_DIRS.discard(tmp)


class PlantSource:
    """An opened ``plant``: one :class:`FmuPlant` per sample time, reused across runs.

    Attributes
    ----------
    spec : str
        As given.
    label : str
        ``physics`` or the FMU's file name.
    path : Path
        The FMU.
    names : dict of str to str
        Role -> FMU variable.
    """

    def __init__(self, spec: str, path: Path, names: Mapping[str, str], what: str,
                 stack: contextlib.ExitStack) -> None:
        self.spec, self.path, self.names, self.what = spec, path, dict(names), what
        self.label = "physics" if spec == "physics" else Path(spec).name
        self._stack = stack
        self._plants: dict[float, FmuPlant] = {}

    def plant(self, sample_time: float) -> FmuPlant:
        """The plant FMU stepped at ``sample_time`` (s), instantiated on first use.

        Raises
        ------
        FmuError
            If the FMU's step size does not divide ``sample_time`` (naming ``plant``).
        """
        key = round(float(sample_time), 15)
        if key not in self._plants:
            with naming_argument("plant"):
                self._plants[key] = FmuPlant(self.path, sample_time=sample_time,
                                             names=self.names, what=self.what)
        return self._plants[key]

    @functools.cached_property
    def data_top(self) -> float | None:
        """The highest pressure of the training data of the model the FMU carries (bar):
        ``None`` for the physics plant and for an FMU without an ebs-surrogate model file."""
        if self.spec == "physics":
            return None
        from .surrogate_file import surrogate_data_top

        return surrogate_data_top(self.path, self.names.get(OUTPUTS[0], OUTPUTS[0]))

    @property
    def fatal(self) -> bool:
        """True once an instance answered ``fmi2Fatal``: the FMU cannot run again.

        FMI 2.0 says the computations of every instance of the FMU are then corrupted.
        """
        return any(plant.fatal for plant in self._plants.values())

    def close(self) -> None:
        """Free every instance and a temporary physics FMU."""
        for plant in self._plants.values():
            plant.close()
        self._plants.clear()
        self._stack.close()

    def __enter__(self) -> PlantSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def plant_file(path: Path, argument: str = "plant") -> tuple[Path, Mapping[str, object] | None]:
    """The FMU and the ``[map]`` table of a plant file (``fmu = "their.fmu"``, ``[map]``).

    Parameters
    ----------
    path : Path
        The ``.toml`` file; a relative ``fmu`` is taken relative to its folder.
    argument : str
        The argument the file came from, named at the start of every message.

    Returns
    -------
    tuple of (Path, mapping or None)

    Raises
    ------
    FmuError
        A missing or unreadable file, an unknown key, no ``fmu``, a ``map`` that is no table.
    """
    if not path.is_file():
        raise FmuError(f"{argument} {path}: plant file not found", argument=argument)
    doc = read_toml(path, f"{argument} {path}", FmuError, argument=argument)
    extra = sorted(set(doc) - {"fmu", "map"})
    if extra:
        raise FmuError(f"{argument} {path}: unknown key `{extra[0]}`; allowed: fmu, map",
                       argument=argument)
    fmu = doc.get("fmu")
    if not isinstance(fmu, str) or not fmu:
        raise FmuError(f"{argument} {path}: missing key `fmu` (the plant FMU file)",
                       argument=argument)
    table = doc.get("map")
    if table is not None and not isinstance(table, dict):
        raise FmuError(f"{argument} {path}: `map` must be a table", argument=argument)
    fmu_path = Path(fmu)
    return (fmu_path if fmu_path.is_absolute() else path.parent / fmu_path), table


def open_plant(spec: str | Path, *, plant_map: str | Mapping[str, str] | None = None,
               check_sample_time: float | None = SAMPLE_TIME) -> PlantSource:
    """Open the plant ``spec`` (see the module docstring) and check its variables and units.

    Parameters
    ----------
    spec : str or Path
        ``physics``, ``PLANT.fmu`` or ``PLANT.toml``.
    plant_map : str or mapping, optional
        ``plunger_cmd=...,actuator_pressure=...,actuator_volume=...``.
    check_sample_time : float or None
        Sample time the plant is first instantiated and checked with (s); ``None`` checks
        nothing yet (the first :meth:`PlantSource.plant` call does).

    Notes
    -----
    Open the plant before a controller FMU: an instantiated pythonfmu FMU puts its
    ``resources/`` (with its own copy of pythonfmu, without the build binaries) first on
    ``sys.path``, after which building the ``physics`` FMU in the same process would fail.

    Raises
    ------
    EbsError
        Missing file, an FMU without the mapped variables or with units that cannot be
        converted, a bad plant file -- one line each, naming ``plant`` or ``plant_map``
        (:attr:`~ebs_surrogate.errors.EbsError.argument`).
    """
    text = str(spec)
    stack = contextlib.ExitStack()
    try:
        names = dict(PLANT_ROLES)
        if text == "physics":
            path = stack.enter_context(build_physics_fmu())
            what = "plant physics"
        elif text.endswith(".toml"):
            path, table = plant_file(Path(text))
            with naming_argument("plant"):
                names = parse_map(table, names, option=f"plant {text} [map]")
            what = f"plant {text}: fmu {path}"
        else:
            path = Path(text)
            what = f"plant {text}"
            if not path.is_file():
                raise FmuError(f"plant {path}: FMU not found (give an .fmu file, a plant "
                               ".toml or `physics`)", argument="plant")
        with naming_argument("plant_map"):
            names = parse_map(plant_map, names, option="plant_map")
        if not path.is_file():
            raise FmuError(f"{what}: FMU not found", argument="plant")
        source = PlantSource(text, path, names, what, stack)
        if check_sample_time is not None:
            source.plant(check_sample_time)
        return source
    except BaseException:
        stack.close()
        raise

