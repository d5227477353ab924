"""Export a surrogate model as a native FMI 2.0 co-simulation FMU (C99, no Python on the target).

The FMU holds

* ``sources/``: the generated constants of the model (:mod:`ebs_surrogate.fmu.native_codegen`), the
  hand-written C runtime of the package (``ebs_surrogate/fmu/native/ebs_freerun.c`` — the guarded
  free run, the C twin of :class:`ebs_surrogate.runtime.narx.FreeRun` — and ``ebs_fmi2.c``,
  the FMI 2.0 wrapper), the FMI 2.0 headers (BSD-2-Clause, Modelica Association) and a
  ``README.txt`` with the commands to rebuild; all listed in ``<SourceFiles>``;
* ``binaries/linux64``, ``win64`` and ``darwin64`` (universal x86_64 + arm64), cross-compiled by
  :mod:`ebs_surrogate.fmu.native_build` (zig), or the host platform alone without zig;
* ``resources/model.json``: the model file it was generated from (for provenance only);
* the same ``modelDescription.xml`` as the pythonfmu FMU of the model (variables, value
  references, units, start values, ``DefaultExperiment``, ``ModelStructure``), with
  ``needsExecutionTool="false"``.

The zip is written with sorted entries and fixed time stamps, so the same model file and
package version give a byte-identical FMU.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from xml.etree import ElementTree as ET

from .. import __version__
from ..errors import DataError, ModelFileError
from ..identification.modelfile import load_model
from ..runtime.narx import NarxModel
from ..signals import unit_of
from .common import (
    check_out_path,
    check_variable_names,
    finish_fmu,
    fmu_description,
    model_guid,
    model_identifier,
    xml_fixer,
    zip_entry,
)
from .native_build import PLATFORMS, build_binaries, compile_flags
from .native_codegen import generate_model_sources

__all__ = ["RUNTIME_SOURCES", "export_native_fmu"]

_NATIVE = Path(__file__).parent / "native"
#: Hand-written C files of the runtime (package data), then the FMI 2.0 headers.
RUNTIME_SOURCES = ("ebs_freerun.h", "ebs_freerun.c", "ebs_fmi2.c")
_FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
_C_FILES = ("ebs_model.c", "ebs_freerun.c", "ebs_fmi2.c")
_LOG_CATEGORIES = (
    ("logStatusWarning", "Log messages with fmi2Warning status."),
    ("logStatusDiscard", "Log messages with fmi2Discard status."),
    ("logStatusError", "Log messages with fmi2Error status."),
    ("logStatusFatal", "Log messages with fmi2Fatal status."),
    ("logAll", "Log all messages."),
)


def export_native_fmu(
    model_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    *,
    validate: bool = True,
    progress: Callable[[str], None] | None = None,
    use_zig: bool | None = None,
) -> Path:
    """Export a surrogate model file as a native (C) FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    model_path : path-like
        Model file written by :func:`ebs_surrogate.identification.modelfile.save_model`.
    out_path : path-like
        Target ``.fmu`` file; written only once complete (and validated).
    validate : bool
        Check the result with ``fmpy.validation.validate_fmu`` before moving it into place.
    progress : callable, optional
        Called with one-line messages: each compiler run, the slow first Windows build, and
        the platforms missing when the host compiler had to stand in for zig.
    use_zig : bool, optional
        Force (True) or forbid (False) the zig cross-compiler; default: use it if installed.

    Returns
    -------
    Path
        ``out_path``.

    Raises
    ------
    ModelFileError
        If the model file is missing or invalid.
    DataError
        If ``out_path`` is not a writable ``.fmu`` path.
    FmuError
        If no compiler is available, compilation fails or the FMU does not validate.
    """
    source = Path(model_path)
    model = load_model(source)
    check_variable_names(model.structure.inputs, model.structure.outputs, str(source))
    out = check_out_path(out_path)
    ident = model_identifier(model.name)
    runtime = {name: (_NATIVE / name).read_bytes() for name in RUNTIME_SOURCES}
    runtime.update({name: (_NATIVE / "fmi2" / name).read_bytes() for name in _FMI_HEADERS})
    model_bytes = source.read_bytes()
    guid = model_guid(model_bytes, [__version__.encode(), *runtime.values()])
    try:
        generated = generate_model_sources(model, identifier=ident, guid=guid)
    except ValueError as exc:  # a constant C cannot hold (NaN), which the loader keeps out
        raise ModelFileError(f"{source}: cannot be exported: {exc}") from None
    sources: dict[str, bytes] = {
        **{name: text.encode() for name, text in generated.items()},
        **runtime,
        "README.txt": _sources_readme(ident).encode(),
    }
    try:
        tmp_ctx = tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent)
    except OSError as exc:
        raise DataError(f"out_path {out}: cannot write ({exc.strerror or exc})",
                       argument="out_path") from None
    with tmp_ctx as tmp_name:
        tmp = Path(tmp_name)
        src = tmp / "sources"
        src.mkdir()
        for name, data in sources.items():
            (src / name).write_bytes(data)
        built = build_binaries(src, _C_FILES, ident, progress=progress, use_zig=use_zig)
        if built.note and progress is not None:
            progress(built.note)
        files = {
            "modelDescription.xml": model_description(model, ident, guid, built.compiler),
            **{f"sources/{name}": data for name, data in sorted(sources.items())},
            **built.binaries,
            "resources/model.json": model_bytes,
        }
        final = tmp / "final.fmu"
        _write_zip(final, files)
        finish_fmu(final, out, validate=validate)
    return out


def model_description(model: NarxModel, ident: str, guid: str, compiler: str) -> bytes:
    """``modelDescription.xml`` of the native FMU: the pythonfmu FMU's, for a C runtime.

    Value references, variable order, causalities, variabilities, descriptions, start values and
    units are those the pythonfmu surrogate slave declares; units, exact start values and the
    ``ModelStructure`` are completed by the same :func:`ebs_surrogate.fmu.common.xml_fixer`.
    """
    st = model.structure
    description = fmu_description(model)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": model.name,
        "guid": guid,
        "generationTool": f"ebs-surrogate {__version__} (native C runtime, {compiler})",
        "variableNamingConvention": "structured",
        "description": description,
        "author": "ebs-surrogate",
        "version": str(model.provenance.get("package_version", __version__)),
    })
    cs = ET.SubElement(root, "CoSimulation", {
        "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "modelIdentifier": ident,
        "canNotUseMemoryManagementFunctions": "true",
    })
    files = ET.SubElement(cs, "SourceFiles")
    for name in _C_FILES:
        ET.SubElement(files, "File", name=name)
    cats = ET.SubElement(root, "LogCategories")
    for name, text in _LOG_CATEGORIES:
        ET.SubElement(cats, "Category", name=name, description=text)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0",
                  stepSize=repr(float(model.sample_time)))
    variables = ET.SubElement(root, "ModelVariables")

    def add(name: str, causality: str, variability: str, kind: str, *,
            initial: str | None = None, description: str | None = None,
            start: str | None = None) -> None:
        attrs = {"name": name, "valueReference": str(len(variables))}
        if description:
            attrs["description"] = description
        attrs.update(causality=causality, variability=variability)
        if initial:
            attrs["initial"] = initial
        sv = ET.SubElement(variables, "ScalarVariable", attrs)
        ET.SubElement(sv, kind, {} if start is None else {"start": start})

    for name in st.inputs:
        add(name, "input", "continuous", "Real", description="input, held over each sample "
            "interval", start=repr(model.input_start(name)))
    for name in st.outputs:
        add(name, "output", "continuous", "Real", initial="calculated")
    add("extrapolating", "output", "discrete", "Boolean", initial="calculated",
        description="a regressor left the training range (or the free-run guard acted) "
        "during the last step")  # the text of the pythonfmu slave, word for word
    add("clamp_inputs", "parameter", "fixed", "Boolean", initial="exact", start="false",
        description="clamp regressors to the training range (else extrapolate)")
    for name, y0 in zip(st.outputs, model.initial_outputs.tolist(), strict=True):
        add(f"{name}_initial", "parameter", "fixed", "Real", initial="exact", start=repr(y0),
            description=f"output {name} before the first sample")
    units = {name: model.units.get(name, "") or unit_of(name) for name in st.inputs + st.outputs}
    units.update({f"{name}_initial": units[name] for name in st.outputs})
    starts = {f"{n}_initial": float(v) for n, v in zip(st.outputs, model.initial_outputs,
                                                      strict=True)}
    fix = xml_fixer(model_name=model.name, units=units, starts=starts,
                    initial_deps={name: f"{name}_initial" for name in st.outputs})
    return fix(ET.tostring(root, encoding="UTF-8", xml_declaration=True))


def _sources_readme(ident: str) -> str:
    flags = " ".join(compile_flags())
    return f"""C sources of the ebs-surrogate native FMU `{ident}` (C99, needs only libm).

ebs_model.h/.c   constants of the model, generated from the model file
ebs_freerun.h/.c guarded free run of the CANFIS/NARX model
ebs_fmi2.c       FMI 2.0 co-simulation wrapper
fmi2*.h          FMI 2.0 headers (Modelica Association, 2-Clause BSD licence, see each file)

Rebuild the shared library of the FMU for your platform from this folder, for example:

  Linux:   cc {flags} -o {ident}.so ebs_model.c ebs_freerun.c ebs_fmi2.c -lm
  macOS:   cc {flags} -o {ident}.dylib ebs_model.c ebs_freerun.c ebs_fmi2.c
  Windows: zig cc -target x86_64-windows-gnu {flags} -o {ident}.dll ebs_model.c ebs_freerun.c \
ebs_fmi2.c

and put it into binaries/<platform>/ of the FMU (platforms: {", ".join(PLATFORMS)}).
Keep -ffp-contract=off: fused multiply-adds would change the results in the last bits.
To link it into one program with other source-code FMUs, add -DFMI2_FUNCTION_PREFIX={ident}_
(the FMI functions become {ident}_fmi2DoStep, ...; the runtime's own names get the prefix too).
"""


def _write_zip(path: Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` as a zip with sorted entries and fixed time stamps (reproducible)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(files):
            zf.writestr(zip_entry(name), files[name])
