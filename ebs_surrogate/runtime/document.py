"""The layout of a model document and the checks of its sections (FMUs ship this file).

What a model file may hold: its format and version, the keys of each version, and the plausible
ranges of its values (sample time, training ranges, MF widths and centres, initial outputs).
Each ``read_*`` function checks one section of a document and returns it in the form
:class:`.model.NarxModel` keeps; :meth:`.model.NarxModel.from_document` calls them in order.
Numpy and the standard library only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import canfis
from .doc_fields import (
    json_float_list,
    json_number,
    json_object,
    json_range_pair,
    json_text,
    limit_list,
)
from .structure import NarxStructure

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "DOCUMENT_KEYS", "VERSION_KEYS", "SAMPLE_TIME_RANGE",
           "MIN_WIDTH_SPANS", "MIN_RANGE_SPAN", "MAX_CENTER_SPANS", "MAX_VALUE", "usable_span",
           "check_premise_ranges", "document_version", "read_sample_time", "read_training_range",
           "read_initial_outputs", "read_output_range", "read_output_limits", "read_units"]

#: ``format`` field of every model document.
MODEL_FORMAT = "ebs-surrogate-model"
#: Version of the model document layout this code writes.  It also reads version 1, whose models
#: carry no output range (their free run is guarded on the regressors only), and version 2, whose
#: models carry no output limits.
MODEL_VERSION = 3
#: Every key of a model document, in the order the writer writes them.
DOCUMENT_KEYS = ("format", "version", "name", "description", "sample_time", "structure",
                 "units", "canfis", "training_range", "initial_outputs", "output_range",
                 "guard_margin", "state_margin", "arx", "output_limits", "metrics", "provenance")
#: The keys of a document of each version: version 2 added the output range, the guard margins
#: and the ARX, version 3 the output limits.
VERSION_KEYS = {
    1: ("format", "version", "name", "description", "sample_time", "structure", "units",
        "canfis", "training_range", "initial_outputs", "metrics", "provenance"),
    2: tuple(k for k in DOCUMENT_KEYS if k != "output_limits"),
    MODEL_VERSION: DOCUMENT_KEYS,
}
#: Smallest and largest sample time a model file may have, in seconds.
SAMPLE_TIME_RANGE = (1e-9, 1e6)
#: Smallest MF width a model file may have, in spans of its term's training range.  Training
#: keeps every width at or above ``min_width_fraction`` (default 1e-3) spans; a hundredth of
#: that still loads, a narrower width is a damaged file.
MIN_WIDTH_SPANS = 1e-5
#: Smallest span of a training range, relative to the larger of 1 and the magnitudes of its
#: ends.  A double resolves about 2e-16 of a value, and data are at most 1e100
#: (``data.container.MAX_MAGNITUDE``); a narrower (a subnormal) span leaves the smallest MF width
#: a file may have (:data:`MIN_WIDTH_SPANS` spans), its reciprocal or a record's extent in spans
#: outside the doubles (``evaluate`` overflowed, the native export computed NaN constants).
MIN_RANGE_SPAN = 1e-200
#: Largest magnitude of an initial output of a model file: that of a data value
#: (``data.container.MAX_MAGNITUDE``; training starts from a mean of the data).
MAX_VALUE = 1e100
#: Largest distance of an MF centre from the middle of its term's training range, in spans.
#: Trained centres stay within a few spans; this is generous on purpose.
MAX_CENTER_SPANS = 1e3


def usable_span(lo: float, hi: float) -> bool:
    """Whether the range ``lo`` to ``hi`` spans a finite number of at least
    :data:`MIN_RANGE_SPAN` times the larger of 1 and its ends' magnitudes."""
    span = hi - lo
    return math.isfinite(span) and span >= MIN_RANGE_SPAN * max(abs(lo), abs(hi), 1.0)


def check_premise_ranges(key: str, params: canfis.CanfisParams, lower: np.ndarray,
                          upper: np.ndarray) -> None:
    """Refuse MF widths and centres that no training gives for the terms' ranges (each of
    which spans at least :data:`MIN_RANGE_SPAN`, so the smallest width allowed is a normal
    double)."""
    for i, (cen, lw) in enumerate(zip(params.centers, params.log_widths, strict=True)):
        lo, hi = float(lower[i]), float(upper[i])
        span = hi - lo
        if not usable_span(lo, hi):
            raise ValueError(f"`{key}`: the training range of input {i} spans {span!r}, not "
                             f"at least {MIN_RANGE_SPAN:g} times its scale")
        mid = 0.5 * (lo + hi)
        for k, (c, w) in enumerate(zip(cen.tolist(), lw.tolist(), strict=True)):
            width = math.exp(w) if w < 709.0 else math.inf
            if not (math.isfinite(width) and width >= MIN_WIDTH_SPANS * span):
                raise ValueError(
                    f"`{key}.log_widths[{i}][{k}]` is {w!r}: width {width:.3g} is not a finite "
                    f"number of at least {MIN_WIDTH_SPANS:g} times the term's training range "
                    f"({span:.6g})")
            if not abs(c - mid) <= MAX_CENTER_SPANS * span:
                raise ValueError(
                    f"`{key}.centers[{i}][{k}]` is {c!r}: more than {MAX_CENTER_SPANS:g} times "
                    f"the term's training range ({span:.6g}) from its middle ({mid:.6g})")



def document_version(doc: Any) -> int:
    """The version of model document ``doc``, once its format, version and keys are checked.

    Every key is known (:data:`DOCUMENT_KEYS`) and one of its version (:data:`VERSION_KEYS`);
    a version-3 document has all of them, versions 1 and 2 at least those without defaults.

    Raises
    ------
    ValueError
        Naming the field at fault.
    """
    if not isinstance(doc, dict):
        raise ValueError("model document is not a JSON object")
    if doc.get("format") != MODEL_FORMAT:
        raise ValueError(f"`format` is {doc.get('format')!r}, expected {MODEL_FORMAT!r}")
    version = doc.get("version")
    if type(version) is not int or version not in (1, 2, MODEL_VERSION):
        raise ValueError(
            f"`version` is {version!r}; this tool reads versions 1 to {MODEL_VERSION}"
        )
    unknown = [k for k in doc if k not in DOCUMENT_KEYS]
    if unknown:
        raise ValueError(f"unknown field(s) {', '.join(map(repr, unknown))}")
    newer = [k for k in doc if k not in VERSION_KEYS[version]]
    if newer:  # a changed `version` would drop them without a word
        since = min(v for v, keys in VERSION_KEYS.items() if newer[0] in keys)
        raise ValueError(
            f"`{newer[0]}` is a field of version {since} on; a version-{version} file "
            "has none (is `version` right?)")
    required = DOCUMENT_KEYS if version >= 3 else (
        "name", "sample_time", "structure", "canfis", "training_range", "initial_outputs")
    missing = [k for k in required if k not in doc]
    if missing:
        raise ValueError(f"missing field(s): {', '.join(missing)}")
    return version


def read_sample_time(doc: dict[str, Any]) -> float:
    """``sample_time`` of a document: a number within :data:`SAMPLE_TIME_RANGE`."""
    sample_time = json_number("sample_time", doc["sample_time"])
    lo_t, hi_t = SAMPLE_TIME_RANGE
    if not lo_t <= sample_time <= hi_t:
        raise ValueError(f"`sample_time` must be from {lo_t:g} to {hi_t:g} s, "
                         f"got {sample_time!r}")
    return sample_time


def read_training_range(doc: dict[str, Any], structure: NarxStructure
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``training_range`` of a document: the lower and upper end of every term, each range
    non-empty and of a usable span (:func:`usable_span`)."""
    n_terms = len(structure.terms)
    lower, upper = json_range_pair("training_range", doc["training_range"], n_terms)
    for j, term in enumerate(structure.terms):
        lo_j, hi_j = float(lower[j]), float(upper[j])
        if not lo_j < hi_j:
            raise ValueError(
                f"`training_range` of term {j} `{term.name}` is empty (lower "
                f"{lo_j!r} >= upper {hi_j!r}); a trained term always varies")
        span = hi_j - lo_j  # a Python float: inf, not a numpy overflow warning
        if not usable_span(lo_j, hi_j):
            raise ValueError(
                f"`training_range` of term {j} `{term.name}` spans {span!r} ({lo_j!r} to "
                f"{hi_j!r}), not a finite number of at least {MIN_RANGE_SPAN:g} times the "
                "larger of 1 and its ends' magnitudes; a trained term varies by more")
    return lower, upper


def read_initial_outputs(doc: dict[str, Any], n_y: int) -> np.ndarray:
    """``initial_outputs`` of a document: ``n_y`` numbers of magnitude at most
    :data:`MAX_VALUE`."""
    y0 = np.array(json_float_list("initial_outputs", doc["initial_outputs"], n_y))
    for k, value in enumerate(y0.tolist()):
        if not abs(value) <= MAX_VALUE:
            raise ValueError(f"`initial_outputs[{k}]` is {value!r}, beyond the "
                             f"{MAX_VALUE:g} that data may reach (training starts from a "
                             "mean of them)")
    return y0


def read_output_range(doc: dict[str, Any], version: int, structure: NarxStructure
                      ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``output_range`` of a document (``None, None`` where a version-1 or -2 file has none)."""
    n_y = len(structure.outputs)
    out_lo = out_hi = None
    orng = doc.get("output_range") if version >= 2 else None
    if orng is None and version >= 3:
        raise ValueError("`output_range` is null; a version-3 file has the outputs' "
                         "training range (the output guard)")
    if orng is not None:
        out_lo, out_hi = json_range_pair("output_range", orng, n_y)
        for j, name in enumerate(structure.outputs):
            if not math.isfinite(float(out_hi[j]) - float(out_lo[j])):  # the guard's span
                raise ValueError(
                    f"`output_range` of `{name}` ({float(out_lo[j])!r} to "
                    f"{float(out_hi[j])!r}) spans more than the largest double")
    return out_lo, out_hi


def read_output_limits(doc: dict[str, Any], version: int
                       ) -> tuple[np.ndarray, np.ndarray] | None:
    """``output_limits`` of a document (``-inf`` / ``inf`` for a null), or None."""
    limits = None
    lim_doc = doc.get("output_limits") if version >= 3 else None
    if lim_doc is not None:
        if not isinstance(lim_doc, dict) or set(lim_doc) != {"lower", "upper"}:
            raise ValueError("`output_limits` needs exactly `lower` and `upper`")
        limits = (limit_list("output_limits.lower", lim_doc["lower"], -math.inf),
                  limit_list("output_limits.upper", lim_doc["upper"], math.inf))
    return limits


def read_units(doc: dict[str, Any], structure: NarxStructure) -> dict[str, Any]:
    """``units`` of a document: a text for some or all of the inputs and outputs."""
    signals = structure.inputs + structure.outputs
    units = json_object("units", doc.get("units", {}))
    for key, val in units.items():
        if key not in signals:
            raise ValueError(f"`units` names `{key}`, which is neither an input nor an "
                             "output")
        json_text(f"units.{key}", val)
    return dict(units)
