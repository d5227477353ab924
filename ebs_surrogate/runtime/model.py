"""The model document: a CANFIS model, its structure, ranges and guard (FMUs ship this file).

:class:`NarxModel` is what a model file holds (``to_document`` / ``from_document``); its guard
bounds are applied by :class:`.narx.FreeRun`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import canfis
from .structure import NarxStructure, text_fault

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "GUARD_MARGIN", "STATE_MARGIN", "RUNAWAY_SPANS",
           "DOCUMENT_KEYS", "VERSION_KEYS", "SAMPLE_TIME_RANGE", "MIN_WIDTH_SPANS",
           "MIN_RANGE_SPAN", "MAX_CENTER_SPANS", "MAX_MARGIN_SPANS", "MAX_VALUE", "NarxModel",
           "params_to_dict", "params_from_dict"]

#: ``format`` field of every model document.
MODEL_FORMAT = "ebs-surrogate-model"
#: Version of the model document layout this code writes.  It also reads version 1, whose models
#: carry no output range (their free run is guarded on the regressors only), and version 2, whose
#: models carry no output limits.
MODEL_VERSION = 3
#: Default free-run guard margin of outputs and input-only terms, in spans of the training range.
GUARD_MARGIN = 0.5
#: Default free-run guard margin of terms with a fed-back output, in spans of the training range.
STATE_MARGIN = 0.0
#: A fed-back output further than this many training-range widths outside the range of its
#: regressor is runaway: an FMU discards the step (:meth:`NarxModel.runaway_bounds`).
RUNAWAY_SPANS = 100.0


@dataclass(frozen=True)
class NarxModel:
    """A trained CANFIS model with its structure, ranges and metadata.

    Parameters
    ----------
    name : str
        Model name (also the FMU's model identifier stem).
    structure : NarxStructure
        Regressor structure.
    params : canfis.CanfisParams
        Fuzzy-system parameters; ``params.n_inputs == len(structure.terms)``.
    sample_time : float
        Sample time in seconds.
    lower, upper : ndarray of shape (n_terms,)
        Range of each regressor seen in training.
    initial_outputs : ndarray of shape (n_outputs,)
        Outputs before the first sample (free run and FMU start).
    output_lower, output_upper : ndarray of shape (n_outputs,), optional
        Range of each output seen in training (the output guard); ``None`` leaves the outputs
        unbounded (models of file version 1).
    guard_margin : float
        Free-run guard margin of outputs and input-only terms, in spans of the training ranges
        (module docstring).
    state_margin : float
        Free-run guard margin of terms that contain a fed-back output.
    output_limits : (ndarray, ndarray), optional
        Lower and upper limit of each output (``-inf`` / ``inf`` where it has none): the free
        run holds an output at its limit (a saturation, part of the model; see
        :mod:`.narx`; a fed-back output is fed back as held).  ``None`` (the default, and
        every file before version 3) means none.
    arx : canfis.CanfisParams, optional
        The linear ARX of the same regressors (a one-rule model), the baseline every report
        prints beside the model.
    units : dict of str to str
        Unit of every input and output signal.
    metrics : dict
        Training and validation metrics (free-form, JSON-able).
    provenance : dict
        Data hash, seed, package version, settings (free-form, JSON-able).
    """

    name: str
    structure: NarxStructure
    params: canfis.CanfisParams
    sample_time: float
    lower: np.ndarray
    upper: np.ndarray
    initial_outputs: np.ndarray
    units: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    output_lower: np.ndarray | None = None
    output_upper: np.ndarray | None = None
    guard_margin: float = GUARD_MARGIN
    arx: canfis.CanfisParams | None = None
    state_margin: float = STATE_MARGIN
    output_limits: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        n_terms = len(self.structure.terms)
        if self.params.n_inputs != n_terms:
            raise ValueError(
                f"`params` has {self.params.n_inputs} inputs, structure has {n_terms} terms"
            )
        if self.params.n_outputs != len(self.structure.outputs):
            raise ValueError(
                f"`params` has {self.params.n_outputs} outputs, "
                f"structure has {len(self.structure.outputs)}"
            )
        for key, size in (("lower", n_terms), ("upper", n_terms)):
            arr = np.asarray(getattr(self, key), dtype=float)
            if arr.shape != (size,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"`training_range.{key}` must be {size} finite numbers, got "
                                 f"shape {arr.shape}{_nonfinite_text(arr)}")
            object.__setattr__(self, key, arr)
        y0 = np.asarray(self.initial_outputs, dtype=float)
        if y0.shape != (len(self.structure.outputs),) or not np.all(np.isfinite(y0)):
            raise ValueError(
                f"`initial_outputs` must be {len(self.structure.outputs)} finite numbers, got "
                f"shape {y0.shape}{_nonfinite_text(y0)}"
            )
        object.__setattr__(self, "initial_outputs", y0)
        n_y = len(self.structure.outputs)
        if (self.output_lower is None) != (self.output_upper is None):
            raise ValueError("`output_lower` and `output_upper` must be given together")
        if self.output_lower is not None:
            for key in ("output_lower", "output_upper"):
                arr = np.asarray(getattr(self, key), dtype=float)
                if arr.shape != (n_y,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"`{key}` must be {n_y} finite numbers, got shape "
                                     f"{arr.shape}{_nonfinite_text(arr)}")
                object.__setattr__(self, key, arr)
            if np.any(self.output_lower > self.output_upper):
                raise ValueError("`output_lower` exceeds `output_upper`")
        if np.any(self.lower > self.upper):
            raise ValueError("`training_range`: `lower` exceeds `upper`")
        if self.arx is not None and (
            self.arx.n_inputs != n_terms or self.arx.n_outputs != n_y or self.arx.n_rules != 1
        ):
            raise ValueError("`arx` must be a one-rule model of the same terms and outputs")
        for key in ("guard_margin", "state_margin"):
            val = getattr(self, key)
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"`{key}` must be a number >= 0, got {val}")
        if not (math.isfinite(self.sample_time) and self.sample_time > 0):
            raise ValueError(f"`sample_time` must be a positive number, got {self.sample_time}")
        if self.output_limits is not None:
            object.__setattr__(self, "output_limits", self._checked_limits(self.output_limits))

    def _checked_limits(self, limits: Any) -> tuple[np.ndarray, np.ndarray]:
        st = self.structure
        n_y = len(st.outputs)
        try:
            lo, hi = (np.asarray(b, dtype=float) for b in limits)
        except (TypeError, ValueError):
            raise ValueError("`output_limits` must be a pair of number lists") from None
        for key, arr in (("lower", lo), ("upper", hi)):
            if arr.shape != (n_y,) or np.any(np.isnan(arr)):
                raise ValueError(f"`output_limits.{key}` has shape {arr.shape}, expected "
                                 f"({n_y},) without NaN")
        if np.any(lo > hi):
            raise ValueError("`output_limits`: `lower` exceeds `upper`")
        if self.output_lower is not None and self.output_upper is not None:
            # A limit holds an output at a bound its data reach (a floor such as cavitation);
            # one beyond the whole training range would hold the output there at every sample.
            for j in np.flatnonzero((lo >= self.output_upper) | (hi <= self.output_lower)):
                raise ValueError(
                    f"`output_limits` of `{st.outputs[j]}` ({lo[j]:g} to {hi[j]:g}) leaves none "
                    f"of its training range ({self.output_lower[j]:g} to "
                    f"{self.output_upper[j]:g}); a limit lies within the data")
        return lo, hi

    def limits_by_output(self) -> dict[str, tuple[float, float]]:
        """``{output name: (lower, upper)}`` of every output that has a limit (``-inf`` /
        ``inf`` on a side without one); empty without limits."""
        if self.output_limits is None:
            return {}
        return {name: (float(lo), float(hi)) for name, lo, hi in
                zip(self.structure.outputs, *self.output_limits, strict=True)
                if lo > -math.inf or hi < math.inf}

    def limited_samples(self, Y: Any) -> np.ndarray:
        """Where a free run's outputs ``Y`` (n_samples, n_outputs) sit at an output limit.

        The free run sets a limited output to the limit itself, so equality marks every
        sample the limit held (an unlimited output lands exactly on it with probability 0).
        """
        Y = np.asarray(Y, dtype=float)
        if self.output_limits is None:
            return np.zeros(Y.shape[0], dtype=bool)
        lo, hi = self.output_limits
        return np.any((Y == lo) | (Y == hi), axis=1)

    def guard_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bounds of the free-run guard: regressor lower/upper, output lower/upper.

        Training ranges widened on each side by ``state_margin`` spans (terms with a fed-back
        output) or ``guard_margin`` spans (input-only terms, outputs); outputs are unbounded
        when the model has no output range.
        """
        margin = self.guard_margin
        st = self.structure
        term_margin = np.array([
            self.state_margin if any(sig in st.outputs for sig, _, _ in t.parts()) else margin
            for t in st.terms
        ])
        span = self.upper - self.lower
        xlo, xhi = self.lower - term_margin * span, self.upper + term_margin * span
        if self.output_lower is None or self.output_upper is None:
            inf = np.full(len(self.structure.outputs), np.inf)
            return xlo, xhi, -inf, inf
        yspan = self.output_upper - self.output_lower
        return xlo, xhi, self.output_lower - margin * yspan, self.output_upper + margin * yspan

    def input_start(self, name: str) -> float:
        """FMU start value of input ``name``: 0 inside the training range of its terms, else
        the lower end of that range (both FMU runtimes declare it)."""
        terms = self.structure.terms
        lows = [float(self.lower[j]) for j, t in enumerate(terms) if t.signal == name]
        highs = [float(self.upper[j]) for j, t in enumerate(terms) if t.signal == name]
        if not lows or min(lows) <= 0.0 <= max(highs):
            return 0.0
        return min(lows)

    def runaway_bounds(self, name: str) -> tuple[float, float]:
        """Finite bounds beyond which output ``name`` counts as runaway (:data:`RUNAWAY_SPANS`
        widths of the training range of its plain fed-back terms; unbounded if it has none)."""
        big = sys.float_info.max
        idx = [j for j, t in enumerate(self.structure.terms) if t.signal == name and not t.plus]
        if not idx:
            return -big, big
        lo = min(float(self.lower[j]) for j in idx)
        hi = max(float(self.upper[j]) for j in idx)
        margin = RUNAWAY_SPANS * max(hi - lo, 1e-9 * max(abs(lo), abs(hi)), 1e-300)
        return max(lo - margin, -big), min(hi + margin, big)

    def arx_model(self) -> NarxModel:
        """The ARX baseline as a model of its own (same structure, ranges and guard).

        Raises
        ------
        ValueError
            If the model carries no ARX.
        """
        if self.arx is None:
            raise ValueError("the model carries no ARX baseline")
        return dataclasses.replace(self, name=f"{self.name}-arx", params=self.arx, arx=None,
                                   output_limits=None)

    def to_document(self) -> dict[str, Any]:
        """The JSON-able model document (format and version first)."""
        out_range = None
        if self.output_lower is not None and self.output_upper is not None:
            out_range = {
                "lower": [float(v) for v in self.output_lower],
                "upper": [float(v) for v in self.output_upper],
            }
        return {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "name": self.name,
            "description": self.description,
            "sample_time": float(self.sample_time),
            "structure": self.structure.to_dict(),
            "units": {
                k: self.units.get(k, "") for k in self.structure.inputs + self.structure.outputs
            },
            "canfis": params_to_dict(self.params),
            "training_range": {
                "lower": [float(v) for v in self.lower],
                "upper": [float(v) for v in self.upper],
            },
            "initial_outputs": [float(v) for v in self.initial_outputs],
            "output_range": out_range,
            "guard_margin": float(self.guard_margin),
            "state_margin": float(self.state_margin),
            "arx": None if self.arx is None else params_to_dict(self.arx),
            "output_limits": None if self.output_limits is None else {
                key: [float(v) if math.isfinite(v) else None for v in arr]
                for key, arr in zip(("lower", "upper"), self.output_limits, strict=True)
            },
            "metrics": self.metrics,
            "provenance": self.provenance,
        }

    @classmethod
    def from_document(cls, doc: Any) -> NarxModel:
        """Build a model from a document, checking format, version, keys, types and ranges.

        Every key of the document is known (:data:`DOCUMENT_KEYS`) and one of its version
        (:data:`VERSION_KEYS`: a file of an earlier version with a later field is refused, not
        read as that version without it); a version-3 document has all of them, with an
        ``arx`` and an ``output_range`` (the writer always writes them); versions 1 and 2 may
        lack the fields of their version that have defaults.  Numbers are JSON numbers (not
        strings or booleans), lags integers from 1 to :data:`~.structure.MAX_LAG`, the sample
        time within :data:`SAMPLE_TIME_RANGE`, every training range non-empty, and every MF
        width and centre plausible for its term's training range (:data:`MIN_WIDTH_SPANS`,
        :data:`MAX_CENTER_SPANS`).

        Raises
        ------
        ValueError
            One line naming the field at fault (e.g. ``structure.terms[2].lag``) and what is
            wrong with it.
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
        structure = NarxStructure.from_dict(doc["structure"])
        n_terms, n_y = len(structure.terms), len(structure.outputs)
        sample_time = _number("sample_time", doc["sample_time"])
        lo_t, hi_t = SAMPLE_TIME_RANGE
        if not lo_t <= sample_time <= hi_t:
            raise ValueError(f"`sample_time` must be from {lo_t:g} to {hi_t:g} s, "
                             f"got {sample_time!r}")
        lower, upper = _range_pair("training_range", doc["training_range"], n_terms)
        for j, term in enumerate(structure.terms):
            lo_j, hi_j = float(lower[j]), float(upper[j])
            if not lo_j < hi_j:
                raise ValueError(
                    f"`training_range` of term {j} `{term.name}` is empty (lower "
                    f"{lo_j!r} >= upper {hi_j!r}); a trained term always varies")
            span = hi_j - lo_j  # a Python float: inf, not a numpy overflow warning
            if not _usable_span(lo_j, hi_j):
                raise ValueError(
                    f"`training_range` of term {j} `{term.name}` spans {span!r} ({lo_j!r} to "
                    f"{hi_j!r}), not a finite number of at least {MIN_RANGE_SPAN:g} times the "
                    "larger of 1 and its ends' magnitudes; a trained term varies by more")
        y0 = np.array(_float_list("initial_outputs", doc["initial_outputs"], n_y))
        for k, value in enumerate(y0.tolist()):
            if not abs(value) <= MAX_VALUE:
                raise ValueError(f"`initial_outputs[{k}]` is {value!r}, beyond the "
                                 f"{MAX_VALUE:g} that data may reach (training starts from a "
                                 "mean of them)")
        out_lo = out_hi = None
        orng = doc.get("output_range") if version >= 2 else None
        if orng is None and version >= 3:
            raise ValueError("`output_range` is null; a version-3 file has the outputs' "
                             "training range (the output guard)")
        if orng is not None:
            out_lo, out_hi = _range_pair("output_range", orng, n_y)
            for j, name in enumerate(structure.outputs):
                if not math.isfinite(float(out_hi[j]) - float(out_lo[j])):  # the guard's span
                    raise ValueError(
                        f"`output_range` of `{name}` ({float(out_lo[j])!r} to "
                        f"{float(out_hi[j])!r}) spans more than the largest double")
        margin = _margin("guard_margin", doc.get("guard_margin", GUARD_MARGIN))
        state_margin = _margin("state_margin", doc.get(
            "state_margin", STATE_MARGIN if version >= 2 else margin))
        params = params_from_dict(doc["canfis"], "canfis")
        arx_doc = doc.get("arx")
        if arx_doc is None and version >= 3:
            raise ValueError("`arx` is null; a version-3 file has the ARX baseline (the free "
                             "run's guard uses it)")
        arx = None if arx_doc is None else params_from_dict(arx_doc, "arx")
        for key, par in (("canfis", params), ("arx", arx)):
            if par is not None and par.n_inputs == n_terms:
                _check_premise_ranges(key, par, lower, upper)
        limits = None
        lim_doc = doc.get("output_limits") if version >= 3 else None
        if lim_doc is not None:
            if not isinstance(lim_doc, dict) or set(lim_doc) != {"lower", "upper"}:
                raise ValueError("`output_limits` needs exactly `lower` and `upper`")
            limits = (_limit_list("output_limits.lower", lim_doc["lower"], -math.inf),
                      _limit_list("output_limits.upper", lim_doc["upper"], math.inf))
        signals = structure.inputs + structure.outputs
        units = _object("units", doc.get("units", {}))
        for key, val in units.items():
            if key not in signals:
                raise ValueError(f"`units` names `{key}`, which is neither an input nor an "
                                 "output")
            _text(f"units.{key}", val)
        return cls(
            name=check_model_name(_text("name", doc["name"])),
            structure=structure,
            params=params,
            sample_time=sample_time,
            lower=lower,
            upper=upper,
            initial_outputs=y0,
            units=dict(units),
            metrics=_metrics(doc.get("metrics", {})),
            provenance=_provenance(doc.get("provenance", {})),
            description=_text("description", doc.get("description", ""), lines=True),
            output_lower=out_lo,
            output_upper=out_hi,
            guard_margin=margin,
            state_margin=state_margin,
            arx=arx,
            output_limits=limits,
        )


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
#: Largest guard or state margin of a model file, in spans of the training range: a guard
#: as wide as the runaway bounds (:data:`RUNAWAY_SPANS`) would no longer act before a run
#: counts as runaway (training writes :data:`GUARD_MARGIN` and :data:`STATE_MARGIN`).
MAX_MARGIN_SPANS = RUNAWAY_SPANS
#: Largest magnitude of an initial output of a model file: that of a data value
#: (``data.container.MAX_MAGNITUDE``; training starts from a mean of the data).
MAX_VALUE = 1e100
#: Largest distance of an MF centre from the middle of its term's training range, in spans.
#: Trained centres stay within a few spans; this is generous on purpose.
MAX_CENTER_SPANS = 1e3


def _usable_span(lo: float, hi: float) -> bool:
    """Whether the range ``lo`` to ``hi`` spans a finite number of at least
    :data:`MIN_RANGE_SPAN` times the larger of 1 and its ends' magnitudes."""
    span = hi - lo
    return math.isfinite(span) and span >= MIN_RANGE_SPAN * max(abs(lo), abs(hi), 1.0)


def _check_premise_ranges(key: str, params: canfis.CanfisParams, lower: np.ndarray,
                          upper: np.ndarray) -> None:
    """Refuse MF widths and centres that no training gives for the terms' ranges (each of
    which spans at least :data:`MIN_RANGE_SPAN`, so the smallest width allowed is a normal
    double)."""
    for i, (cen, lw) in enumerate(zip(params.centers, params.log_widths, strict=True)):
        lo, hi = float(lower[i]), float(upper[i])
        span = hi - lo
        if not _usable_span(lo, hi):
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


def _margin(name: str, value: Any) -> float:
    """A guard margin of a model file: a number from 0 to :data:`MAX_MARGIN_SPANS`."""
    margin = _number(name, value)
    if not 0.0 <= margin <= MAX_MARGIN_SPANS:
        raise ValueError(f"`{name}` is {margin!r}; a model file's margins are from 0 to "
                         f"{MAX_MARGIN_SPANS:g} spans of the training range (training writes "
                         f"{GUARD_MARGIN:g} and {STATE_MARGIN:g})")
    return margin


def _number(name: str, value: Any) -> float:
    """A finite JSON number (not a bool, not a string) as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"`{name}` must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"`{name}` must be a finite number, got {value!r}")
    return float(value)


def _text(name: str, value: Any, *, lines: bool = False) -> str:
    """``value`` if it is a string that an FMU's model description (XML 1.0) and UTF-8 can hold:
    no control characters (tab and line breaks allowed with ``lines``), no lone surrogates
    (:func:`~.structure.text_fault`)."""
    if not isinstance(value, str):
        raise ValueError(f"`{name}` must be a string, got {value!r}")
    fault = text_fault(value, lines=lines)
    if fault is not None:
        raise ValueError(f"`{name}` contains {fault}")
    return value


#: Longest model name: it becomes the FMU's model name, and (shortened to
#: ``fmu.common.IDENTIFIER_CHARS``) its identifier and binary file name.
NAME_CHARS = 200


def check_model_name(value: str) -> str:
    """``value`` if it can name a model (at most :data:`NAME_CHARS` characters, none of them a
    control character or one that UTF-8 or XML 1.0 cannot hold, which no FMU model description
    can hold), else ``ValueError``."""
    if len(value) > NAME_CHARS:
        raise ValueError(f"the model name has {len(value)} characters, more than {NAME_CHARS}")
    fault = text_fault(value)
    if fault is not None:
        raise ValueError(f"the model name contains {fault}")
    return value


def _metrics(value: Any) -> dict[str, Any]:
    """``metrics`` as a dict, with the fields the tool reads back checked: ``model_verdicts``
    and ``verdicts`` lists of text, ``closed_loop_check`` an object whose ``verdicts`` is one
    (``evaluate`` prints them).  The rest is free-form."""
    metrics = dict(_object("metrics", value))
    for key in ("model_verdicts", "verdicts"):
        if key in metrics:
            _text_list(f"metrics.{key}", metrics[key])
    if "closed_loop_check" in metrics:
        check = _object("metrics.closed_loop_check", metrics["closed_loop_check"])
        if "verdicts" in check:
            _text_list("metrics.closed_loop_check.verdicts", check["verdicts"])
    return metrics


def _text_list(name: str, value: Any) -> list[str]:
    """A JSON list of strings (:func:`_text`, line breaks allowed)."""
    if not isinstance(value, list):
        shown = "null" if value is None else type(value).__name__
        raise ValueError(f"`{name}` must be a list of strings, got {shown}")
    return [_text(f"{name}[{k}]", v, lines=True) for k, v in enumerate(value)]


def _provenance(value: Any) -> dict[str, Any]:
    """``provenance`` as a dict; its ``package_version``, the FMU's ``version`` attribute, is
    text (:func:`_text`)."""
    prov = dict(_object("provenance", value))
    if "package_version" in prov:
        _text("provenance.package_version", prov["package_version"])
    return prov


def _object(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        shown = "null" if value is None else type(value).__name__
        raise ValueError(f"`{name}` must be a JSON object, got {shown}")
    return value


def _range_pair(name: str, value: Any, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``{"lower": [...], "upper": [...]}`` of ``size`` finite numbers each, lower <= upper."""
    if not isinstance(value, dict) or set(value) != {"lower", "upper"}:
        raise ValueError(f"`{name}` must be a JSON object with exactly `lower` and `upper`")
    lo = np.array(_float_list(f"{name}.lower", value["lower"], size))
    hi = np.array(_float_list(f"{name}.upper", value["upper"], size))
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        raise ValueError(f"`{name}`: `lower[{bad[0]}]` exceeds `upper[{bad[0]}]`")
    return lo, hi


def _nonfinite_text(arr: np.ndarray) -> str:
    """`` with NaN or inf`` if ``arr`` has a non-finite value, else nothing."""
    return "" if np.all(np.isfinite(arr)) else " with NaN or inf"


def _limit_list(name: str, value: Any, none: float) -> np.ndarray:
    """A list of numbers or nulls (no limit: ``none``) as an array."""
    if not isinstance(value, list):
        raise ValueError(f"`{name}` must be a list of numbers or nulls")
    return np.array(_float_list(name, [none if v is None else v for v in value],
                                finite=False))


def _float_list(name: str, value: Any, size: int | None = None, *,
                finite: bool = True) -> list[float]:
    """A JSON list of numbers (of length ``size`` if given; finite if ``finite``)."""
    if not isinstance(value, list):
        shown = "null" if value is None else type(value).__name__
        raise ValueError(f"`{name}` must be a list of numbers, got {shown}")
    if size is not None and len(value) != size:
        raise ValueError(f"`{name}` has {len(value)} values, expected {size}")
    for k, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            shown = "null" if v is None else type(v).__name__
            raise ValueError(f"`{name}[{k}]` must be a number, got {shown}")
        if finite and not math.isfinite(v):
            raise ValueError(f"`{name}[{k}]` must be a finite number, got {v!r}")
    return [float(v) for v in value]


def params_to_dict(params: canfis.CanfisParams) -> dict[str, Any]:
    """JSON-able dict of plain Python lists/floats; inverse of :func:`params_from_dict`."""
    return {
        "n_mfs": list(params.n_mfs),
        "centers": [[float(v) for v in c] for c in params.centers],
        "log_widths": [[float(v) for v in s] for s in params.log_widths],
        "consequents": params.consequents.tolist(),
    }


def params_from_dict(data: Any, where: str = "canfis") -> canfis.CanfisParams:
    """Build and validate :class:`~.canfis.CanfisParams` from :func:`params_to_dict` output.

    Parameters
    ----------
    data : dict
        ``{"n_mfs", "centers", "log_widths", "consequents"}``.
    where : str
        Name of the parameters in messages (``canfis`` or ``arx``).

    Raises
    ------
    ValueError
        On missing or unknown keys, wrong types or inconsistent shapes; the message names the
        field (e.g. ``canfis.log_widths[0][1]``).
    """
    if not isinstance(data, dict):
        raise ValueError(f"`{where}`: CANFIS parameters must be a dict, got "
                         f"{type(data).__name__}")
    keys = ("n_mfs", "centers", "log_widths", "consequents")
    missing = [k for k in keys if k not in data]
    if missing:
        raise ValueError(f"`{where}`: CANFIS parameters miss keys {missing}; found "
                         f"{sorted(data)}")
    extra = sorted(set(data) - set(keys))
    if extra:
        raise ValueError(f"`{where}`: CANFIS parameters have unknown keys {extra}")
    n_mfs = data["n_mfs"]
    if not isinstance(n_mfs, list) or not n_mfs or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in n_mfs
    ):
        raise ValueError(f"`{where}.n_mfs` must be a non-empty list of integers >= 1, got "
                         f"{n_mfs!r}")
    seqs = {}
    for name in ("centers", "log_widths"):
        seq = data[name]
        if not isinstance(seq, list) or len(seq) != len(n_mfs):
            raise ValueError(f"`{where}.{name}` must be a list of {len(n_mfs)} lists (one per "
                             f"input), got {_shape_text(seq)}")
        seqs[name] = tuple(np.array(_float_list(f"{where}.{name}[{i}]", c, n))
                           for i, (c, n) in enumerate(zip(seq, n_mfs, strict=True)))
    n_rules = math.prod(n_mfs)
    if n_rules > MAX_FILE_RULES:
        raise ValueError(f"`{where}.n_mfs` gives {n_rules} rules; a model file has at most "
                         f"{MAX_FILE_RULES}")
    flag = _first_bool(data["consequents"])
    if flag is not None:  # numpy would read true as 1
        raise ValueError(f"`{where}.consequents{flag}` must be a number, got a boolean")
    try:
        raw = np.array(data["consequents"])
    except (TypeError, ValueError):
        raise ValueError(f"`{where}.consequents` must be a nested list of shape "
                         f"({n_rules}, {len(n_mfs) + 1}, n_outputs) of numbers") from None
    if raw.dtype.kind not in "if":
        raise ValueError(f"`{where}.consequents` must contain only numbers, got dtype "
                         f"{raw.dtype}")
    try:
        return canfis.CanfisParams(tuple(n_mfs), seqs["centers"], seqs["log_widths"],
                                   raw.astype(np.float64))
    except ValueError as exc:
        raise ValueError(f"`{where}`: {exc}") from None


#: Largest number of rules a model file may have (training allows at most 4096).
MAX_FILE_RULES = 4096


def _first_bool(value: Any) -> str | None:
    """The index (``[3][1][0]``) of the first boolean in nested lists ``value``, or None."""
    stack: list[tuple[str, Any]] = [("", value)]
    while stack:
        where, node = stack.pop()
        if isinstance(node, bool):
            return where
        if isinstance(node, list):
            stack.extend(reversed([(f"{where}[{k}]", v) for k, v in enumerate(node)]))
    return None


def _shape_text(seq: Any) -> str:
    return f"{len(seq)} entries" if isinstance(seq, list) else type(seq).__name__
