"""The one FMU host: FMI 2.0 co-simulation FMUs stepped through fmpy's ``FMU2Slave``.

Every place of the package that steps an FMU goes through this module: the closed-loop plants
(:class:`ebs_surrogate.closedloop.fmu_plant.FmuPlant`, and with it ``closed-loop --plant`` and
``fidelity``) and controllers (:class:`ebs_surrogate.closedloop.controller_io.FmuController`),
the output check of an exported FMU (:func:`ebs_surrogate.fmu.check.step_fmu`, used by the
demo) and the conformance suite (:mod:`ebs_surrogate.fmu.conformance`, which makes its
instances with :func:`instantiate_slave`).

* :func:`read_cosim_description` reads a model description with fmpy and checks it is FMI 2.0
  co-simulation; :func:`instantiate_slave` makes and instantiates fmpy's ``FMU2Slave`` from an
  extracted FMU (fmpy's ``instantiate_fmu`` gives no instance name and builds fresh logger
  callbacks per instance, which the conformance suite cannot use: it tells the messages of
  several instances apart by name through one set of callbacks).
* :class:`CoSimFmu` binds *ports* -- roles the harness knows (e.g. ``plunger_cmd`` in mm) -- to
  FMU variables by name; the variable's unit, read from the model description, is converted
  exactly to the harness unit (:func:`ebs_surrogate.units.conversion`).
* :class:`~ebs_surrogate.fmu.calls.RealCalls` (:meth:`CoSimFmu.real_calls`) steps at every
  sample (:mod:`ebs_surrogate.fmu.calls`).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import interrupts
from ..errors import FmuError
from ..fileio import TEMPORARY_DIRS
from ..units import Conversion, conversion
from .calls import FATAL, FmuCallError, RealCalls

__all__ = [
    "FATAL",
    "Port",
    "CoSimFmu",
    "RealCalls",
    "FmuCallError",
    "read_cosim_description",
    "instantiate_slave",
    "check_binary",
    "parse_map",
    "variable_unit",
]


#: fmpy slaves whose FMU answered ``fmi2Fatal``: kept referenced until the process ends, never
#: freed, so that their shared libraries stay loaded (see :meth:`CoSimFmu.note_status`).
FATAL_INSTANCES: list[Any] = []


@dataclass(frozen=True)
class Port:
    """A harness signal bound to an FMU variable.

    Attributes
    ----------
    role : str
        Harness name (``"plunger_cmd"``).
    causality : {"input", "output"}
        Seen from the FMU.
    unit : str or None
        Harness unit; ``None`` takes the variable's values as they are (no conversion).
    """

    role: str
    causality: str
    unit: str | None


def parse_map(text: str | Mapping[str, Any] | None, defaults: Mapping[str, str], *, option: str
              ) -> dict[str, str]:
    """Parse ``role=variable,...`` (or a TOML ``[map]`` table) into role -> FMU variable name.

    Parameters
    ----------
    text : str or mapping or None
        The map; roles it does not mention keep their entry of ``defaults``.
    defaults : mapping of str to str
        Every known role and its default variable.
    option : str
        Named in error messages.

    Raises
    ------
    FmuError
        Naming ``option`` on an unknown role, a missing ``=``, an empty name, or one variable
        for two roles.
    """
    out = dict(defaults)
    roles = list(defaults)
    if text is None:
        return out
    if isinstance(text, Mapping):
        pairs = list(text.items())
    else:
        pairs = []
        for item in (t.strip() for t in text.split(",")):
            if not item:
                continue
            if "=" not in item:
                raise FmuError(f"{option}: expected ROLE=VARIABLE, got {item!r}")
            key, value = item.split("=", 1)
            pairs.append((key.strip(), value.strip()))
    for key, value in pairs:
        if key not in out:
            raise FmuError(f"{option}: unknown role `{key}`; known: {', '.join(roles)}")
        if not isinstance(value, str) or not value:
            raise FmuError(f"{option}: `{key}` needs a variable name")
        out[key] = value
    roles_of: dict[str, list[str]] = {}
    for key, value in out.items():
        roles_of.setdefault(value, []).append(key)
    shared = {v: r for v, r in roles_of.items() if len(r) > 1}
    if shared:
        var, both = next(iter(shared.items()))
        raise FmuError(f"{option}: `{var}` is mapped to {' and '.join(f'`{r}`' for r in both)};"
                       " each role needs its own variable")
    return out


def variable_unit(var: Any) -> str:
    """Unit of an fmpy ``ScalarVariable`` (its own, else its declared type's), or ``""``."""
    unit = getattr(var, "unit", None)
    if not unit and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return str(unit or "")


class CoSimFmu:
    """An instantiated FMI 2.0 co-simulation FMU with ports bound by name.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    ports : sequence of Port
        Harness signals the FMU must provide.
    names : mapping of str to str
        Role -> FMU variable name (roles not in it use their own name).
    what : str
        How the FMU is named in messages (``"--plant model.fmu"``).
    instance_name : str
        FMI instance name.

    Raises
    ------
    FmuError
        Unreadable FMU, not FMI 2.0 co-simulation, missing or wrongly declared variables, or a
        unit that cannot be converted exactly (all problems listed at once, one line).
    """

    def __init__(self, path: str | Path, ports: Sequence[Port], names: Mapping[str, str], *,
                 what: str, instance_name: str) -> None:
        from fmpy import extract

        self.path = Path(path)
        self.what = what
        md = read_cosim_description(self.path, what)
        problems: list[str] = []
        variables = {v.name: v for v in md.modelVariables}
        self.conversions: dict[str, Conversion] = {}
        self.refs: dict[str, int] = {}
        for port in ports:
            name = names.get(port.role, port.role)
            label = f"`{name}`" if name == port.role else f"`{name}` (for {port.role})"
            var = variables.get(name)
            if var is None:
                problems.append(f"missing {port.causality} {label}")
                continue
            if var.causality != port.causality or var.type != "Real":
                article = "an" if var.type[:1] in ("E", "I") else "a"  # an Integer, Enumeration
                problems.append(f"{label} is {article} {var.type} {var.causality}, expected a "
                                f"Real {port.causality}")
                continue
            unit = variable_unit(var)
            try:
                self.conversions[port.role] = (
                    Conversion(unit, unit) if port.unit is None
                    else conversion(unit, port.unit, variable=f"variable {label}")
                )
            except FmuError as exc:
                problems.append(str(exc))
            self.refs[port.role] = var.valueReference
        if problems:
            raise FmuError(f"{what}: " + "; ".join(problems))
        self.model_description = md
        self.variables = variables
        step = md.defaultExperiment.stepSize if md.defaultExperiment else None
        self.step_size: float | None = float(step) if step is not None else None
        self._tmp = tempfile.mkdtemp(prefix="ebs-fmu-")
        TEMPORARY_DIRS.add(self._tmp)
        self.fmu: Any = None
        self.initialised = False
        #: True once a call of this instance answered fmi2Fatal (see :meth:`note_status`)
        self.fatal = False
        try:
            unzip = extract(str(self.path), unzipdir=self._tmp)
            check_binary(unzip, md.coSimulation.modelIdentifier, what)
            self.fmu = instantiate_slave(unzip, md.guid, md.coSimulation.modelIdentifier,
                                         instance_name=instance_name)
        except FmuError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise FmuError(f"{what}: cannot instantiate the FMU: {exc}") from None

    def real_calls(self, inputs: Sequence[str], outputs: Sequence[str],
                   flags: Sequence[str] = ()) -> RealCalls:
        """:class:`RealCalls` for these port roles (and Boolean outputs named in ``flags``).

        Raises
        ------
        FmuError
            If the FMU is closed or a flag is not a Boolean variable.
        """
        if self.fmu is None:
            raise FmuError(f"{self.what}: the FMU is closed")
        flag_refs = []
        for name in flags:
            var = self.variables.get(name)
            if var is None or var.type != "Boolean":
                raise FmuError(f"{self.what}: `{name}` is not a Boolean variable")
            flag_refs.append(int(var.valueReference))
        return RealCalls(self.fmu, [self.refs[r] for r in inputs],
                         [self.refs[r] for r in outputs], flag_refs)

    def substeps(self, sample_time: float) -> int:
        """How many ``doStep`` calls of the FMU's step size make one sample ``sample_time``.

        Raises
        ------
        FmuError
            If the FMU's DefaultExperiment ``stepSize`` does not divide ``sample_time``.
        """
        if self.step_size is None:
            return 1
        h = self.step_size
        ratio = sample_time / h if h > 0 else math.nan
        if not (ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
            raise FmuError(
                f"{self.what} has DefaultExperiment stepSize {h:g} s, which does not divide the "
                f"controller sample time {sample_time:g} s"
            )
        return int(round(ratio))

    def note_status(self, status: int) -> None:
        """Record the status of a call of this instance: after ``fmi2Fatal`` it is never called.

        FMI 2.0.5 (section 2.1.3): after ``fmi2Fatal`` no function of the FMU may be called,
        not ``fmi2Terminate``, ``fmi2Reset`` or ``fmi2FreeInstance`` either.  :meth:`close` then
        keeps the instance (and so its shared library) referenced for the life of the process
        instead of freeing it; :meth:`initialise` refuses.
        """
        if status == FATAL:
            self.fatal = True
        # A pythonfmu FMU answers a Ctrl-C or SIGTERM during its Python step with a failure:
        # the interrupt is what happened, so it is raised instead (:mod:`..interrupts`).
        interrupts.raise_pending()

    def initialise(self, start_values: Mapping[int, float] | None = None) -> None:
        """(Re-)initialise at time 0 (``fmi2Reset`` first if it ran before).

        Raises
        ------
        FmuError
            If the FMU refuses to initialise, or an earlier call answered ``fmi2Fatal``.
        """
        from fmpy.fmi1 import FMICallException

        if self.fmu is None:
            raise FmuError(f"{self.what}: the FMU is closed")
        if self.fatal:
            raise FmuError(f"{self.what} returned fmi2Fatal earlier: it cannot be "
                           "re-initialised (FMI 2.0 allows no further call)")
        try:
            if self.initialised:
                self.fmu.reset()
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            if start_values:
                self.fmu.setReal(list(start_values), list(start_values.values()))
            self.fmu.exitInitializationMode()
        except FMICallException as exc:
            self.note_status(int(getattr(exc, "status", 3)))
            raise FmuError(f"{self.what} failed to initialise: {exc}") from None
        self.initialised = True

    def close(self) -> None:
        """Terminate and free the instance; delete the unpacked files.

        An instance that answered ``fmi2Fatal`` is neither terminated nor freed: it goes to
        :data:`FATAL_INSTANCES` (see :meth:`note_status`).  fmpy's ``freeInstance`` also
        unloads the shared library, and Python objects a pythonfmu FMU made (its exception
        and traceback) would then crash the garbage collector later in the process.
        """
        fmu, self.fmu = self.fmu, None
        if fmu is not None and self.fatal:
            FATAL_INSTANCES.append(fmu)
        elif fmu is not None:
            try:
                if self.initialised:
                    fmu.terminate()
            except Exception:  # noqa: S110 - best effort while tearing down a failed FMU
                pass
            try:
                fmu.freeInstance()
            except Exception:  # noqa: S110
                pass
        shutil.rmtree(self._tmp, ignore_errors=True)
        TEMPORARY_DIRS.discard(self._tmp)


def declared_fmi_version(path: str | Path) -> str | None:
    """The ``fmiVersion`` attribute of an FMU's ``modelDescription.xml`` (None if unreadable),
    read without parsing the description (whose layout depends on that version)."""
    import re
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf, zf.open("modelDescription.xml") as fh:
            head = fh.read(8192).decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return None
    found = re.search(r"""fmiVersion\s*=\s*["']([^"']*)["']""", head)
    return found.group(1) if found else None


def _has_model_description(path: str | Path) -> bool:
    """False for a zip file without ``modelDescription.xml``; True otherwise (a file that is
    not a zip is left to fmpy's reader and its message)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return "modelDescription.xml" in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return True


def read_cosim_description(path: str | Path, what: str) -> Any:
    """fmpy's model description of an FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    what : str
        How the FMU is named in messages.

    Raises
    ------
    FmuError
        If the file is missing or unreadable, or not FMI 2.0 co-simulation.
    """
    from fmpy import read_model_description

    if Path(path).is_dir():
        raise FmuError(f"{what}: is a folder, expected an FMU file")
    if not Path(path).is_file():
        raise FmuError(f"{what}: FMU not found")
    if not _has_model_description(path):
        raise FmuError(f"{what}: not an FMU (a zip file without modelDescription.xml)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises many types for a bad archive
        version = declared_fmi_version(path)
        if version is not None and not version.startswith("2."):
            raise FmuError(f"{what}: an FMI {version} FMU; FMI 2.0 co-simulation FMUs are "
                           "supported") from None
        raise FmuError(f"{what}: cannot read the FMU: {exc}") from None
    problems: list[str] = []
    if md.fmiVersion != "2.0":
        problems.append(f"FMI version {md.fmiVersion} (need 2.0)")
    if md.coSimulation is None:
        problems.append("a Model Exchange FMU without a co-simulation interface (FMI 2.0 "
                        "co-simulation FMUs are supported)" if md.modelExchange is not None
                        else "no co-simulation interface")
    if problems:
        raise FmuError(f"{what}: " + "; ".join(problems))
    return md


def check_binary(unzip_dir: str | Path, model_identifier: str, what: str) -> None:
    """Check that an extracted FMU has a shared library for this platform.

    Parameters
    ----------
    unzip_dir : path-like
        Where the FMU was extracted.
    model_identifier : str
        ``coSimulation.modelIdentifier`` (the library is ``binaries/<platform>/<id><ext>``).
    what : str
        How the FMU is named in messages.

    Raises
    ------
    FmuError
        Without that library, naming the platforms the FMU has (e.g. an FMU for win64 only).
    """
    from fmpy import platform, sharedLibraryExtension

    binaries = Path(unzip_dir) / "binaries"
    if (binaries / platform / f"{model_identifier}{sharedLibraryExtension}").is_file():
        return
    have = sorted(d.name for d in binaries.iterdir() if d.is_dir()) if binaries.is_dir() else []
    raise FmuError(f"{what}: no binary for this platform (binaries/{platform}/{model_identifier}"
                   f"{sharedLibraryExtension}; the FMU has {', '.join(have) or 'none'})")


def instantiate_slave(unzip_dir: str | Path, guid: str, model_identifier: str, *,
                      instance_name: str, callbacks: Any = None, logging_on: bool = False) -> Any:
    """fmpy ``FMU2Slave`` of an extracted co-simulation FMU, instantiated.

    Parameters
    ----------
    unzip_dir : path-like
        Where the FMU was extracted (``fmpy.extract``).
    guid, model_identifier : str
        From the model description (``guid``, ``coSimulation.modelIdentifier``).
    instance_name : str
        FMI instance name.
    callbacks : fmi2CallbackFunctions, optional
        Passed to ``fmi2Instantiate`` (fmpy's default logger when ``None``).
    logging_on : bool
        ``loggingOn`` of ``fmi2Instantiate``.

    Returns
    -------
    fmpy.fmi2.FMU2Slave
    """
    from fmpy.fmi2 import FMU2Slave

    fmu = FMU2Slave(guid=guid, unzipDirectory=str(unzip_dir), modelIdentifier=model_identifier,
                    instanceName=instance_name)
    fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
    return fmu
