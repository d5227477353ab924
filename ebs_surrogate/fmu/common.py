"""Helpers shared by the FMU builders (pythonfmu in :mod:`.export`, C in :mod:`.native_export`).

The model identifier, the check of the target path, and the completion of
``modelDescription.xml`` (units, exact start values, ``ModelStructure``) are the same for every
runtime, so that a pythonfmu FMU and a native FMU of one model describe themselves alike.
"""

from __future__ import annotations

import hashlib
import os
import re
import uuid
import zipfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from ..errors import DataError, FmuError
from ..fileio import ensure_writable_dir

__all__ = ["BASE_UNITS", "ZIP_TIME", "check_out_path", "check_variable_names", "fmu_description",
           "finish_fmu", "model_guid", "model_identifier", "xml_fixer", "zip_entry"]

#: The time stamp of every entry of an FMU this package writes: the same model file gives a
#: byte-identical FMU, whenever it is exported.
ZIP_TIME = (1980, 1, 1, 0, 0, 0)

# SI base-unit exponents and factor of the units the signal table uses.
BASE_UNITS: dict[str, dict[str, str]] = {
    "bar": {"kg": "1", "m": "-1", "s": "-2", "factor": "100000"},
    "Pa": {"kg": "1", "m": "-1", "s": "-2"},
    "mm": {"m": "1", "factor": "0.001"},
    "m": {"m": "1"},
    "cm3": {"m": "3", "factor": "1e-06"},
    "A": {"A": "1"},
    "s": {"s": "1"},
}


# A variable name of FMI 2.0's "structured" convention (section 2.2.9) without quoted parts:
# identifiers of letters, digits and "_", optional array indices, joined by ".".
_PART = r"[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+(,[0-9]+)*\])?"
_STRUCTURED = re.compile(rf"{_PART}(\.{_PART})*")
#: The variables every surrogate FMU has besides its signals.
FIXED_VARIABLES = ("extrapolating", "clamp_inputs")


def check_variable_names(inputs: tuple[str, ...], outputs: tuple[str, ...], model: str) -> None:
    """Refuse, before anything is built, signals that cannot be FMU variables as named.

    Every input and output becomes a variable of that name, and every output ``y`` also the
    parameter ``y_initial``; with ``extrapolating`` and ``clamp_inputs`` they must be legal
    "structured" names (letters, digits, ``_``, parts joined by ``.``) and all different.

    Raises
    ------
    FmuError
        Naming the first signal that is illegal or clashes, and what to do.
    """
    names = [*inputs, *outputs]
    for name in names:
        if not _STRUCTURED.fullmatch(name):
            raise FmuError(
                f"{model}: signal {name!r} cannot be an FMU variable name (FMI 2.0 structured "
                "names: letters, digits and `_`, not starting with a digit, parts joined by "
                "`.`); rename the column and train again")
    for y in outputs:  # "p[1]" is a name, "p[1]_initial" is not (an index ends its part)
        if not _STRUCTURED.fullmatch(f"{y}_initial"):
            raise FmuError(
                f"{model}: signal {y!r} cannot be an FMU variable name for an output: its "
                f"parameter `{y}_initial` is not an FMI 2.0 structured name (an array index "
                "ends its part); rename the column and train again")
    derived = [*FIXED_VARIABLES, *(f"{y}_initial" for y in outputs)]
    for name in names:
        if name in derived:
            raise FmuError(
                f"{model}: signal {name!r} clashes with the FMU variable of that name "
                f"({', '.join(FIXED_VARIABLES)} and <output>_initial are the FMU's own); "
                "rename the column and train again")


def fmu_description(model: Any) -> str:
    """The FMU's description: the model file's (else its signals), then its structure and
    sample time, which a host user otherwise finds only in the model file."""
    st = model.structure
    head = model.description or (
        f"CANFIS surrogate {model.name}: {', '.join(st.inputs)} -> {', '.join(st.outputs)}")
    return (f"{head}; {len(st.terms)} regressor terms ({', '.join(st.term_names())}), "
            f"{model.params.n_rules} rules, sample time {model.sample_time:g} s")


_GUID_NAMESPACE = uuid.UUID("6f1f3a8e-2f64-5c7e-9d0b-4d3b5e8a1c20")


def model_guid(model_bytes: bytes, runtime: Iterable[bytes]) -> str:
    """Deterministic GUID of an FMU: a UUID5 of the model file and the runtime it ships, so the
    same model file exported again by the same package gets the same GUID, and any change of
    either gets another."""
    h = uuid.uuid5(_GUID_NAMESPACE, model_bytes.hex())
    for blob in runtime:
        h = uuid.uuid5(h, blob.hex())
    return "{" + str(h) + "}"


def model_identifier(name: str) -> str:
    """Sanitise a model name into a C identifier usable as FMI ``modelIdentifier``.

    Non-alphanumeric characters become ``_``; a leading digit (or an empty name) gets the prefix
    ``m_``; one longer than :data:`IDENTIFIER_CHARS` is shortened.  Example: ``"paper n=4"`` →
    ``"paper_n_4"``.
    """
    ident = re.sub(r"[^0-9A-Za-z_]", "_", name.encode("ascii", "replace").decode("ascii"))
    if not ident or ident[0].isdigit():
        ident = "m_" + ident
    if len(ident) > IDENTIFIER_CHARS:  # the binary's file name must stay short
        digest = hashlib.sha256(name.encode("utf-8")).hexdigest()[:8]
        ident = f"{ident[:IDENTIFIER_CHARS - 9]}_{digest}"
    return ident


#: Longest ``modelIdentifier``: a longer one is cut and given 8 hex digits of the name's
#: SHA-256, so that the binary's file name (identifier plus ``.so``/``.dll``/``.dylib``) stays
#: far below the 255 bytes of a file name.
IDENTIFIER_CHARS = 64


def check_out_path(out_path: str | os.PathLike[str]) -> Path:
    """Check that ``out_path`` is a writable ``.fmu`` path (``DataError`` naming ``out_path``)."""
    out = Path(out_path)
    if out.suffix != ".fmu":
        raise DataError(f"out_path {out}: an FMU file name must end in .fmu", argument="out_path")
    if out.is_dir():
        raise DataError(f"out_path {out}: is a directory", argument="out_path")
    ensure_writable_dir(out.parent if str(out.parent) else Path("."), argument="out_path")
    return out


def xml_fixer(
    *,
    model_name: str,
    units: Mapping[str, str],
    starts: Mapping[str, float],
    initial_deps: Mapping[str, str],
    guid: str | None = None,
) -> Callable[[bytes], bytes]:
    """Return a function completing pythonfmu's modelDescription.xml.

    Adds ``UnitDefinitions`` and ``unit`` attributes, exact (repr) start values, the display
    model name, and a complete ``ModelStructure``: every output with ``dependencies=""`` (no
    direct feedthrough: all lags are >= 1) and ``InitialUnknowns`` for the calculated outputs,
    depending on their initial-value parameter if any.  ``guid``, when given, replaces the GUID
    pythonfmu drew at random (and drops the optional ``generationDateAndTime``), so the model
    description of one model file is the same at every export.
    """

    def fix(data: bytes) -> bytes:
        root = ET.fromstring(data)
        root.set("modelName", model_name)
        if guid is not None:
            root.set("guid", guid)
            root.attrib.pop("generationDateAndTime", None)
        variables = root.find("ModelVariables")
        if variables is None:
            raise FmuError("pythonfmu wrote a modelDescription.xml without ModelVariables")
        svs = list(variables)
        index = {sv.get("name"): i + 1 for i, sv in enumerate(svs)}
        used_units: list[str] = []
        for sv in svs:
            name = sv.get("name", "")
            real = sv.find("Real")
            if real is None:
                continue
            unit = units.get(name, "")
            if unit:
                real.set("unit", unit)
                if unit not in used_units:
                    used_units.append(unit)
            if name in starts:
                real.set("start", repr(float(starts[name])))
        if used_units:
            ud = ET.Element("UnitDefinitions")
            for unit in used_units:
                u = ET.SubElement(ud, "Unit", name=unit)
                if unit in BASE_UNITS:
                    ET.SubElement(u, "BaseUnit", BASE_UNITS[unit])
            children = list(root)
            pos = next(
                (i + 1 for i, c in enumerate(children) if c.tag == "CoSimulation"), 0
            )
            root.insert(pos, ud)
        old = root.find("ModelStructure")
        if old is not None:
            root.remove(old)
        structure = ET.SubElement(root, "ModelStructure")
        outputs = [sv for sv in svs if sv.get("causality") == "output"]
        if outputs:
            node = ET.SubElement(structure, "Outputs")
            for sv in outputs:
                ET.SubElement(node, "Unknown", index=str(index[sv.get("name")]), dependencies="")
        initial = [sv for sv in outputs if sv.get("initial", "calculated") == "calculated"]
        if initial:
            node = ET.SubElement(structure, "InitialUnknowns")
            for sv in initial:
                name = sv.get("name", "")
                dep = initial_deps.get(name)
                deps = str(index[dep]) if dep in index else ""
                ET.SubElement(node, "Unknown", index=str(index[name]), dependencies=deps)
        ET.indent(root)
        return ET.tostring(root, encoding="UTF-8", xml_declaration=True)

    return fix


def finish_fmu(final: Path, out: Path, *, validate: bool) -> Path:
    """Check a built FMU with ``fmpy.validation.validate_fmu`` and move it onto ``out``.

    Raises
    ------
    FmuError
        If the FMU does not validate (``out`` is then left untouched).
    DataError
        If ``out`` cannot be written.
    """
    if validate:
        from fmpy.validation import validate_fmu

        problems = validate_fmu(str(final))
        if problems:
            # One line: fmpy's messages can carry a parser's multi-line context.
            first = [str(p).strip().splitlines()[0] if str(p).strip() else "" for p in problems]
            raise FmuError(f"{out.name} does not validate: " + "; ".join(first))
    try:
        os.replace(final, out)
    except OSError as exc:
        raise DataError(f"out_path {out}: cannot write ({exc.strerror or exc})",
                       argument="out_path") from None
    return out


def zip_entry(name: str, external_attr: int = 0o644 << 16) -> zipfile.ZipInfo:
    """A deflated zip entry ``name`` stamped :data:`ZIP_TIME` (reproducible FMUs)."""
    info = zipfile.ZipInfo(name, date_time=ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = external_attr
    return info
