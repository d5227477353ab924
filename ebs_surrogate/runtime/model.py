"""The model: a CANFIS model with its structure, training ranges and guard (FMUs ship this file).

:class:`NarxModel` is what a model file holds; its guard bounds are applied by
:class:`.narx.FreeRun`.  The document it is written to and read from is laid out and checked
in :mod:`.document` (its sections), :mod:`.doc_fields` (single fields) and :mod:`.params_dict`
(the CANFIS parameters); the names of those modules that were defined here are re-exported.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import canfis
from .doc_fields import (
    check_model_name,
    json_number,
    json_text,
    metrics_field,
    nonfinite_text,
    provenance_field,
)
from .document import (
    DOCUMENT_KEYS,
    MAX_CENTER_SPANS,
    MAX_VALUE,
    MIN_RANGE_SPAN,
    MIN_WIDTH_SPANS,
    MODEL_FORMAT,
    MODEL_VERSION,
    SAMPLE_TIME_RANGE,
    VERSION_KEYS,
    check_premise_ranges,
    document_version,
    read_initial_outputs,
    read_output_limits,
    read_output_range,
    read_sample_time,
    read_training_range,
    read_units,
)
from .params_dict import params_from_dict, params_to_dict
from .structure import NarxStructure

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "GUARD_MARGIN", "STATE_MARGIN", "RUNAWAY_SPANS",
           "DOCUMENT_KEYS", "VERSION_KEYS", "SAMPLE_TIME_RANGE", "MIN_WIDTH_SPANS",
           "MIN_RANGE_SPAN", "MAX_CENTER_SPANS", "MAX_MARGIN_SPANS", "MAX_VALUE", "NarxModel",
           "params_to_dict", "params_from_dict"]

#: Default free-run guard margin of outputs and input-only terms, in spans of the training range.
GUARD_MARGIN = 0.5
#: Default free-run guard margin of terms with a fed-back output, in spans of the training range.
STATE_MARGIN = 0.0
#: A fed-back output further than this many training-range widths outside the range of its
#: regressor is runaway: an FMU discards the step (:meth:`NarxModel.runaway_bounds`).
RUNAWAY_SPANS = 100.0
#: Largest guard or state margin of a model file, in spans of the training range: a guard
#: as wide as the runaway bounds (:data:`RUNAWAY_SPANS`) would no longer act before a run
#: counts as runaway (training writes :data:`GUARD_MARGIN` and :data:`STATE_MARGIN`).
MAX_MARGIN_SPANS = RUNAWAY_SPANS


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
                                 f"shape {arr.shape}{nonfinite_text(arr)}")
            object.__setattr__(self, key, arr)
        y0 = np.asarray(self.initial_outputs, dtype=float)
        if y0.shape != (len(self.structure.outputs),) or not np.all(np.isfinite(y0)):
            raise ValueError(
                f"`initial_outputs` must be {len(self.structure.outputs)} finite numbers, got "
                f"shape {y0.shape}{nonfinite_text(y0)}"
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
                                     f"{arr.shape}{nonfinite_text(arr)}")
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
        version = document_version(doc)
        structure = NarxStructure.from_dict(doc["structure"])
        n_terms, n_y = len(structure.terms), len(structure.outputs)
        sample_time = read_sample_time(doc)
        lower, upper = read_training_range(doc, structure)
        y0 = read_initial_outputs(doc, n_y)
        out_lo, out_hi = read_output_range(doc, version, structure)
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
                check_premise_ranges(key, par, lower, upper)
        limits = read_output_limits(doc, version)
        units = read_units(doc, structure)
        return cls(
            name=check_model_name(json_text("name", doc["name"])),
            structure=structure,
            params=params,
            sample_time=sample_time,
            lower=lower,
            upper=upper,
            initial_outputs=y0,
            units=units,
            metrics=metrics_field(doc.get("metrics", {})),
            provenance=provenance_field(doc.get("provenance", {})),
            description=json_text("description", doc.get("description", ""), lines=True),
            output_lower=out_lo,
            output_upper=out_hi,
            guard_margin=margin,
            state_margin=state_margin,
            arx=arx,
            output_limits=limits,
        )


def _margin(name: str, value: Any) -> float:
    """A guard margin of a model file: a number from 0 to :data:`MAX_MARGIN_SPANS`."""
    margin = json_number(name, value)
    if not 0.0 <= margin <= MAX_MARGIN_SPANS:
        raise ValueError(f"`{name}` is {margin!r}; a model file's margins are from 0 to "
                         f"{MAX_MARGIN_SPANS:g} spans of the training range (training writes "
                         f"{GUARD_MARGIN:g} and {STATE_MARGIN:g})")
    return margin
