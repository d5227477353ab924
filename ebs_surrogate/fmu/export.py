"""Build FMI 2.0 co-simulation FMUs with pythonfmu, post-process and validate them.

Two kinds of FMU share one build path:

* :func:`export_model_fmu` — a surrogate model file, with the package's own runtime
  modules (:data:`RUNTIME_MODULES`: the very files, not a copy of the maths) in ``resources/``;
* :func:`export_physics_fmu` — the physics actuator plant, which imports ``ebs_surrogate.plant``
  from the environment of the host.

pythonfmu's ``modelDescription.xml`` lacks units, ``InitialUnknowns`` and dependencies, so it is
rewritten after the build (the binary does not check the GUID) and then checked with
``fmpy.validation.validate_fmu``.  The FMU is built in a temporary directory beside the target and
moved onto it atomically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import DataError, FmuError
from ..fileio import removing_new_folders
from ..identification.modelfile import load_model
from ..signals import unit_of
from ..units import SAMPLE_TIME
from .common import check_out_path as _check_out
from .common import (
    check_variable_names,
    finish_fmu,
    fmu_description,
    model_guid,
    model_identifier,
    zip_entry,
)
from .common import xml_fixer as _xml_fixer

__all__ = [
    "RUNTIMES",
    "PHYSICS_INPUTS",
    "PHYSICS_OUTPUTS",
    "export_model_fmu",
    "export_physics_fmu",
    "model_identifier",
]

#: FMU runtimes of :func:`export_model_fmu` (the first is the default).
RUNTIMES = ("pythonfmu", "native")
#: Inputs of the physics plant FMU (same names as the actuator surrogate).
PHYSICS_INPUTS = ("plunger_cmd",)
#: Outputs of the physics plant FMU.
PHYSICS_OUTPUTS = ("actuator_pressure", "actuator_volume", "plunger_position", "motor_current")

_SLAVES = Path(__file__).parent / "slaves"
_PACKAGE = Path(__file__).parent.parent
#: The package's own modules a pythonfmu surrogate FMU carries in ``resources/`` (the runtime that
#: ships), as paths relative to the ``ebs_surrogate`` package directory.  The one list to change
#: when the runtime moves.
RUNTIME_MODULES: tuple[str, ...] = (
    "runtime/canfis.py", "runtime/structure.py", "runtime/doc_fields.py", "runtime/params_dict.py",
    "runtime/document.py", "runtime/model.py", "runtime/narx.py",
)
#: The slave base every pythonfmu FMU carries next to its concrete slave (files in ``slaves/``).
SLAVE_BASE: tuple[str, ...] = ("slave_base.py", "slave_variables.py", "exit_release.py")
#: The package's own modules the physics FMU carries, as paths relative to the ``ebs_surrogate``
#: package directory: the actuator plant and the two modules it imports.  They keep their places
#: in the FMU's private package, so their relative imports resolve there.
PLANT_MODULES: tuple[str, ...] = ("errors.py", "units.py", "plant/params.py", "plant/actuator.py")


def export_model_fmu(
    model_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    *,
    validate: bool = True,
    runtime: str = "pythonfmu",
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Export a surrogate model file as an FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    model_path : path-like
        Model file written by :func:`ebs_surrogate.identification.modelfile.save_model`.
    out_path : path-like
        Target ``.fmu`` file; its directory is created if needed.
    validate : bool
        Check the result with ``fmpy.validation.validate_fmu`` before moving it into place.
    runtime : {"pythonfmu", "native"}
        ``"pythonfmu"`` (default): Python source run by pythonfmu's binary (needs CPython and
        numpy on the target); ``"native"``: the same model as C99, compiled for linux64, win64
        and darwin64 (:func:`ebs_surrogate.fmu.native_export.export_native_fmu`).
    progress : callable, optional
        Native runtime only: called with one-line progress messages of the compiler.

    Returns
    -------
    Path
        ``out_path``.

    Raises
    ------
    ModelFileError
        If the model file is missing or invalid.
    DataError
        If ``out_path`` is not a writable ``.fmu`` path or ``runtime`` is unknown.
    FmuError
        If pythonfmu (or the C compiler) fails or the FMU does not validate.
    """
    if runtime not in RUNTIMES:
        raise DataError(f"runtime {runtime}: expected one of {', '.join(RUNTIMES)}",
                       argument="runtime")
    with removing_new_folders(Path(out_path).parent):
        if runtime == "native":
            from .native_export import export_native_fmu

            return export_native_fmu(model_path, out_path, validate=validate,
                                     progress=progress)
        return _export_pythonfmu(model_path, out_path, validate=validate)


def _export_pythonfmu(
    model_path: str | os.PathLike[str], out_path: str | os.PathLike[str], *, validate: bool
) -> Path:
    """:func:`export_model_fmu` with the pythonfmu runtime."""
    source = Path(model_path)
    model = load_model(source)  # raises ModelFileError with a one-line message
    check_variable_names(model.structure.inputs, model.structure.outputs, str(source))
    out = _check_out(out_path)
    ident = model_identifier(model.name)
    package, runtime = _runtime_package(
        "ebs_surrogate_slave.py", "surrogate_slave.py",
        [*(_SLAVES / name for name in SLAVE_BASE), *(_PACKAGE / name for name in RUNTIME_MODULES)],
    )
    st = model.structure
    description = fmu_description(model)
    config = {
        "kind": "surrogate",
        "model_identifier": ident,
        "model": "model.json",
        "description": description,
        "version": str(model.provenance.get("package_version", __version__)),
    }
    files = {
        "ebs_fmu.json": json.dumps(config, indent=1).encode(),
        "model.json": source.read_bytes(),
        **runtime,
    }
    units = {name: model.units.get(name, "") or unit_of(name) for name in st.inputs + st.outputs}
    units.update({f"{name}_initial": units[name] for name in st.outputs})
    starts = {f"{n}_initial": float(v) for n, v in zip(st.outputs, model.initial_outputs,
                                                      strict=True)}
    starts.update({n: float(model.input_start(n)) for n in st.inputs})  # as the native FMU
    fix = _xml_fixer(
        model_name=model.name,
        units=units,
        starts=starts,
        initial_deps={name: f"{name}_initial" for name in st.outputs},
        guid=_files_guid(files),
    )
    return _build("ebs_surrogate_slave.py", package, files, out, fix, validate)


def export_physics_fmu(
    out_path: str | os.PathLike[str],
    *,
    params: Any = None,
    sample_time: float = SAMPLE_TIME,
    validate: bool = True,
) -> Path:
    """Export the physics actuator plant as an FMI 2.0 co-simulation FMU.

    The FMU has the actuator surrogate's interface (``plunger_cmd`` → ``actuator_pressure``,
    ``actuator_volume``, plus ``plunger_position``, ``motor_current`` and an always-false
    ``extrapolating``), so a harness drives both through the same fmpy path.

    Parameters
    ----------
    out_path : path-like
        Target ``.fmu`` file.
    params : dataclass instance or object with ``to_dict``/``from_dict``, optional
        Plant parameters, stored as JSON in ``resources/ebs_fmu.json``; default plant if None.
    sample_time : float
        Fixed plant step ``Ts`` in seconds (also ``DefaultExperiment stepSize``).
    validate : bool
        Check the result with ``fmpy.validation.validate_fmu``.

    Returns
    -------
    Path
        ``out_path``.

    Notes
    -----
    The plant code ships in the FMU (:data:`PLANT_MODULES`, standard library only), so the host
    needs pythonfmu's runtime but not ebs-surrogate.  Parameters of
    :class:`~ebs_surrogate.plant.params.PlantParams` use the shipped copy of that class; a
    parameter class of another module is imported from the host's Python.
    """
    if not (isinstance(sample_time, int | float) and sample_time > 0):
        raise DataError(f"`sample_time` must be a positive number of seconds, got {sample_time!r}")
    out = _check_out(out_path)
    package, runtime = _runtime_package(
        "ebs_physics_slave.py", "physics_slave.py", [_SLAVES / name for name in SLAVE_BASE],
        {name: _PACKAGE / name for name in PLANT_MODULES},
    )
    config: dict[str, Any] = {
        "kind": "physics",
        "model_identifier": "ebs_physics_plant",
        "description": "Physics reference actuator plant of ebs-surrogate",
        "version": __version__,
        "sample_time": float(sample_time),
        "inputs": list(PHYSICS_INPUTS),
        "outputs": list(PHYSICS_OUTPUTS),
        "units": {n: unit_of(n) for n in PHYSICS_INPUTS + PHYSICS_OUTPUTS},
        "params": None if params is None else _params_document(params),
    }
    try:
        text = json.dumps(config, indent=1, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise DataError(f"`params` cannot be stored as JSON: {exc}") from None
    files = {"ebs_fmu.json": text.encode(), **runtime}
    fix = _xml_fixer(model_name="ebs_physics_plant", units=config["units"], starts={},
                     initial_deps={}, guid=_files_guid(files))
    return _build("ebs_physics_slave.py", package, files, out, fix, validate)


# -- helpers ------------------------------------------------------------------------------------


def _files_guid(files: Mapping[str, bytes]) -> str:
    """GUID of a pythonfmu FMU from everything it ships besides pythonfmu's own binary."""
    return model_guid(__version__.encode(),
                      [name.encode() + b"\0" + files[name] for name in sorted(files)])


def _runtime_package(
    entry: str, slave_module: str, extra: list[Path], nested: Mapping[str, Path] | None = None,
) -> tuple[str, dict[str, bytes]]:
    """Name (content hash) and files of the FMU's private runtime package.

    ``extra`` files sit at the package's top level; ``nested`` maps a relative path inside the
    package (``"plant/actuator.py"``) to its source, and every folder it names gets an
    ``__init__.py``.
    """
    members = {p.name: p for p in [_SLAVES / slave_module, *extra]}
    members.update(nested or {})
    h = hashlib.sha256((_SLAVES / entry).read_bytes())
    for name, path in members.items():
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    package = f"ebs_runtime_{h.hexdigest()[:12]}"
    files = {f"{package}/{name}": path.read_bytes() for name, path in members.items()}
    init = b'"""Private runtime of one ebs-surrogate FMU."""\n'
    files[f"{package}/__init__.py"] = init
    for name in members:
        parts = name.split("/")[:-1]
        for k in range(1, len(parts) + 1):
            files.setdefault(f"{package}/{'/'.join(parts[:k])}/__init__.py", init)
    return package, files


def _params_document(params: Any) -> dict[str, Any]:
    cls = type(params)
    if hasattr(params, "to_dict"):
        values = params.to_dict()
    elif dataclasses.is_dataclass(params) and not isinstance(params, type):
        values = dataclasses.asdict(params)
    else:
        raise DataError(
            f"`params` must be a dataclass or have to_dict(), got {cls.__name__}"
        )
    module = cls.__module__
    if module == "ebs_surrogate.plant.params":  # the FMU ships this module: use its copy
        module = ".plant.params"
    return {"class": f"{module}:{cls.__qualname__}", "values": values}


def _build(
    entry: str,
    package: str,
    files: Mapping[str, bytes],
    out: Path,
    fix_xml: Callable[[bytes], bytes],
    validate: bool,
) -> Path:
    """Build with pythonfmu in a temp dir beside ``out``, fix the XML, validate, move."""
    from pythonfmu import FmuBuilder  # heavy import, only when building

    try:
        tmp_ctx = tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent)
    except OSError as exc:
        raise DataError(f"out_path {out}: cannot write ({exc.strerror or exc})",
                       argument="out_path") from None
    with tmp_ctx as tmp_name:
        tmp = Path(tmp_name)
        src = tmp / "src"
        src.mkdir()
        # The entry script gets a unique module name too (pythonfmu imports it by name).
        text = (_SLAVES / entry).read_text(encoding="utf-8")
        line = 'RUNTIME = "ebs_runtime"'
        if text.count(line) != 1:
            raise FmuError(f"slave entry script {entry} has no `{line}` line")
        slave = src / f"{Path(entry).stem}_{package.removeprefix('ebs_runtime_')}.py"
        slave.write_text(text.replace(line, f'RUNTIME = "{package}"'), encoding="utf-8")
        tops: set[Path] = set()
        for rel, data in files.items():
            target = src / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
            tops.add(src / Path(rel).parts[0])
        built = tmp / "pythonfmu.fmu"
        path_before = list(sys.path)
        modules_before = set(sys.modules)
        try:
            FmuBuilder.build_FMU(
                slave,
                dest=built,
                project_files=sorted(tops),
                canGetAndSetFMUstate=True,
                canSerializeFMUstate=True,
            )
        except Exception as exc:  # pythonfmu raises bare exceptions of many kinds
            raise FmuError(f"pythonfmu could not build {out.name}: {exc!r}") from None
        finally:
            # pythonfmu leaves its temp dirs on sys.path and the slave in sys.modules.
            sys.path[:] = path_before
            for name in set(sys.modules) - modules_before:
                if name.startswith(("ebs_surrogate_slave_", "ebs_physics_slave_", "ebs_runtime_")):
                    del sys.modules[name]
        final = tmp / "final.fmu"
        _rewrite_zip(built, final, fix_xml)
        finish_fmu(final, out, validate=validate)
    return out


def _rewrite_zip(src: Path, dst: Path, fix_xml: Callable[[bytes], bytes]) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = fix_xml(data)
            # pythonfmu stamps the build time: a fixed one makes the FMU reproducible
            zout.writestr(zip_entry(info.filename, info.external_attr), data)
