"""NARX structure and free-run stepping of a CANFIS model (numpy only: the FMU ships this file).

A model predicts the outputs at sample ``k`` from regressor terms ``signal(k - lag)``: inputs with
``lag >= 1`` (the paper's one-sample output delay: ``O(k)`` is compared with ``R(k + 1)``) and
fed-back outputs with ``lag >= 1``.  In free run the fed-back outputs are the model's own
predictions.  Before the first sample, inputs are held at their first value and outputs at the
initial outputs ``y0``.

The free-run guard
------------------
A first-order TSK model extrapolates linearly, and a free run feeds its own outputs back, so one
excursion outside the training data can grow without bound.  Every free run here (``predict``,
``evaluate``, :class:`ebs_surrogate.estimator.CanfisRegressor`, the closed loop, the FMU, and
the simulation-focus training itself) applies the same guard at every sample, with ``margin``
``= model.guard_margin`` (default :data:`GUARD_MARGIN`):

1. each regressor is bounded to its training range widened by a margin times its span on both
   sides: ``model.state_margin`` (default :data:`STATE_MARGIN`, zero) for a term that contains a
   fed-back output, ``margin`` for a term of inputs only (with ``clamp``, every term to its
   training range itself).  The state margin is zero on purpose: beyond the data, a rule's
   local linear dynamics may be unstable, and a fed-back state allowed to extrapolate even a
   little can run away within the margin;
2. while a *state* term (one made of fed-back outputs only, e.g. ``volume(k-1)``) is outside
   its bounds, the fed-back outputs of that sample come from the model's ARX baseline (the
   linear ARX of the same regressors, evaluated at the bounded regressors) instead of the
   CANFIS; the other outputs still come from the CANFIS.  Bounding the state alone is not
   enough: a CANFIS evaluated at the corner of its data box (say the largest volume with the
   most negative servo error, which no record visits) can keep pushing the state outwards, and
   the run then *latches* at the bound while the input has long moved on.  The ARX is fitted
   to all of the data and is linear (it has no unvisited corners); it brings the state back
   to where the CANFIS was trained.  Models without an ARX (version-1 files) skip this step;
3. each output is bounded to its training range widened by ``margin`` times its span; a
   non-finite output (possible only with absurd parameters) holds the previous output.

A sample where 1, 2 or 3 changed a value is *guarded*: it is counted (:attr:`FreeRun.guard_count`,
``guarded_samples`` in the metrics) and flagged as extrapolating.  Inside the widened ranges the
guard never acts, so a model that stays near its data runs exactly as trained.

This module imports nothing of the package but :mod:`canfis`, so that an FMU can carry both files
in its ``resources/`` folder and import them as top-level modules.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

try:  # inside the package
    from . import canfis
except ImportError:  # pragma: no cover - inside an FMU, canfis.py sits next to this file
    import canfis  # type: ignore[no-redef]

__all__ = [
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "Term",
    "NarxStructure",
    "NarxModel",
    "FreeRun",
    "simulate",
    "simulate_guarded",
    "GUARD_MARGIN",
    "STATE_MARGIN",
    "RUNAWAY_SPANS",
]

#: ``format`` field of every model document.
MODEL_FORMAT = "ebs-surrogate-model"
#: Version of the model document layout this code writes (it also reads version 1, whose models
#: carry no output range: their free run is guarded on the regressors only).
MODEL_VERSION = 2
#: Default free-run guard margin of outputs and input-only terms, in spans of the training range.
GUARD_MARGIN = 0.5
#: Default free-run guard margin of terms with a fed-back output, in spans of the training range.
STATE_MARGIN = 0.0
#: A fed-back output further than this many training-range widths outside the range of its
#: regressor is runaway: an FMU discards the step (:meth:`NarxModel.runaway_bounds`).
RUNAWAY_SPANS = 100.0


@dataclass(frozen=True)
class Term:
    """One regressor: ``signal(k - lag)``, optionally plus weighted other lagged signals.

    Parameters
    ----------
    signal : str
        Input or output signal.
    lag : int
        Samples before the predicted sample (``>= 1``).
    plus : tuple of (str, int, float)
        Further ``(signal, lag, gain)`` parts added to the value: ``x = signal(k - lag) +
        sum gain * other(k - other_lag)``.  A combined regressor such as the servo error
        ``plunger_cmd(k-1) - actuator_volume(k-1) / A_p`` lets a rule grid partition along a
        direction the plain signals do not span.  Empty for the paper's plain regressors.
    """

    signal: str
    lag: int
    plus: tuple[tuple[str, int, float], ...] = ()

    def parts(self) -> tuple[tuple[str, int, float], ...]:
        """Every ``(signal, lag, gain)`` part, the main one (gain 1) first."""
        return ((self.signal, self.lag, 1.0), *self.plus)

    @property
    def name(self) -> str:
        """Readable name such as ``plunger_cmd(k-1)``."""
        text = f"{self.signal}(k-{self.lag})"
        for sig, lag, gain in self.plus:
            text += f" {'-' if gain < 0 else '+'} {abs(gain):.4g}*{sig}(k-{lag})"
        return text

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (``plus`` only when present)."""
        doc: dict[str, Any] = {"signal": self.signal, "lag": int(self.lag)}
        if self.plus:
            doc["plus"] = [
                {"signal": sig, "lag": int(lag), "gain": float(gain)}
                for sig, lag, gain in self.plus
            ]
        return doc

    @classmethod
    def from_dict(cls, doc: Any) -> Term:
        """Inverse of :meth:`to_dict`."""
        plus = tuple(
            (str(p["signal"]), int(p["lag"]), float(p["gain"])) for p in doc.get("plus", [])
        )
        return cls(str(doc["signal"]), int(doc["lag"]), plus)


@dataclass(frozen=True)
class NarxStructure:
    """Which signals and lags feed the model.

    Parameters
    ----------
    inputs : tuple of str
        Exogenous input signals (FMU inputs), in order.
    outputs : tuple of str
        Predicted signals (FMU outputs), in order.
    terms : tuple of Term
        Regressors in model-input order; each names an input or an output and a lag ``>= 1``.
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    terms: tuple[Term, ...]

    def __post_init__(self) -> None:
        names = list(self.inputs) + list(self.outputs)
        if len(set(names)) != len(names):
            raise ValueError(f"signals appear twice among inputs and outputs: {names}")
        if not self.outputs:
            raise ValueError("a model needs at least one output")
        if not self.terms:
            raise ValueError("a model needs at least one regressor term")
        for term in self.terms:
            for sig, lag, gain in term.parts():
                if sig not in names:
                    raise ValueError(f"term `{sig}` is neither an input nor an output")
                if int(lag) != lag or lag < 1:
                    raise ValueError(f"term `{sig}` has lag {lag}; lags must be >= 1")
                if not math.isfinite(gain):
                    raise ValueError(f"term `{term.name}` has a non-finite gain")
        if len(set(self.terms)) != len(self.terms):
            raise ValueError("a regressor term appears twice")

    @property
    def max_lag(self) -> int:
        """Largest lag of any term."""
        return max(lag for t in self.terms for _, lag, _ in t.parts())

    @property
    def feeds_back(self) -> bool:
        """True if any output is fed back (a dynamic NARX model, not a static map)."""
        return any(sig in self.outputs for t in self.terms for sig, _, _ in t.parts())

    def term_names(self) -> list[str]:
        """Readable names such as ``plunger_cmd(k-1)``."""
        return [t.name for t in self.terms]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "terms": [t.to_dict() for t in self.terms],
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> NarxStructure:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` on a malformed description."""
        try:
            terms = tuple(Term.from_dict(t) for t in doc["terms"])
            return cls(tuple(map(str, doc["inputs"])), tuple(map(str, doc["outputs"])), terms)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed `structure`: {exc!r}") from None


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
                raise ValueError(f"`{key}` has shape {arr.shape}, expected ({size},) finite")
            object.__setattr__(self, key, arr)
        y0 = np.asarray(self.initial_outputs, dtype=float)
        if y0.shape != (len(self.structure.outputs),) or not np.all(np.isfinite(y0)):
            raise ValueError(
                f"`initial_outputs` has shape {y0.shape}, expected ({len(self.structure.outputs)},)"
            )
        object.__setattr__(self, "initial_outputs", y0)
        n_y = len(self.structure.outputs)
        if (self.output_lower is None) != (self.output_upper is None):
            raise ValueError("`output_lower` and `output_upper` must be given together")
        if self.output_lower is not None:
            for key in ("output_lower", "output_upper"):
                arr = np.asarray(getattr(self, key), dtype=float)
                if arr.shape != (n_y,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"`{key}` has shape {arr.shape}, expected ({n_y},) finite")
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
        return dataclasses.replace(self, name=f"{self.name}-arx", params=self.arx, arx=None)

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
            "canfis": canfis.params_to_dict(self.params),
            "training_range": {
                "lower": [float(v) for v in self.lower],
                "upper": [float(v) for v in self.upper],
            },
            "initial_outputs": [float(v) for v in self.initial_outputs],
            "output_range": out_range,
            "guard_margin": float(self.guard_margin),
            "state_margin": float(self.state_margin),
            "arx": None if self.arx is None else canfis.params_to_dict(self.arx),
            "metrics": self.metrics,
            "provenance": self.provenance,
        }

    @classmethod
    def from_document(cls, doc: Any) -> NarxModel:
        """Build a model from a document, checking format, version and shapes.

        Raises
        ------
        ValueError
            With a message naming the field at fault.
        """
        if not isinstance(doc, dict):
            raise ValueError("model document is not a JSON object")
        if doc.get("format") != MODEL_FORMAT:
            raise ValueError(f"`format` is {doc.get('format')!r}, expected {MODEL_FORMAT!r}")
        version = doc.get("version")
        if version not in (1, MODEL_VERSION) or isinstance(version, bool):
            raise ValueError(
                f"`version` is {version!r}; this tool reads versions 1 to {MODEL_VERSION}"
            )
        missing = [
            k
            for k in ("name", "sample_time", "structure", "canfis", "training_range",
                      "initial_outputs")
            if k not in doc
        ]
        if missing:
            raise ValueError(f"missing field(s): {', '.join(missing)}")
        rng = doc["training_range"]
        if not isinstance(rng, dict) or "lower" not in rng or "upper" not in rng:
            raise ValueError("`training_range` needs `lower` and `upper`")
        try:
            sample_time = float(doc["sample_time"])
        except (TypeError, ValueError):
            raise ValueError("`sample_time` is not a number") from None
        out_lo = out_hi = None
        if version >= 2:
            orng = doc.get("output_range")
            if orng is not None:
                if not isinstance(orng, dict) or "lower" not in orng or "upper" not in orng:
                    raise ValueError("`output_range` needs `lower` and `upper`")
                out_lo = np.asarray(orng["lower"], dtype=float)
                out_hi = np.asarray(orng["upper"], dtype=float)
        try:
            margin = float(doc.get("guard_margin", GUARD_MARGIN))
            state_margin = float(doc.get("state_margin", STATE_MARGIN if version >= 2 else margin))
        except (TypeError, ValueError):
            raise ValueError("`guard_margin` or `state_margin` is not a number") from None
        arx_doc = doc.get("arx")
        arx = None if arx_doc is None else canfis.params_from_dict(arx_doc)
        return cls(
            name=str(doc["name"]),
            structure=NarxStructure.from_dict(doc["structure"]),
            params=canfis.params_from_dict(doc["canfis"]),
            sample_time=sample_time,
            lower=np.asarray(rng["lower"], dtype=float),
            upper=np.asarray(rng["upper"], dtype=float),
            initial_outputs=np.asarray(doc["initial_outputs"], dtype=float),
            units={str(k): str(v) for k, v in dict(doc.get("units", {})).items()},
            metrics=dict(doc.get("metrics", {})),
            provenance=dict(doc.get("provenance", {})),
            description=str(doc.get("description", "")),
            output_lower=out_lo,
            output_upper=out_hi,
            guard_margin=margin,
            state_margin=state_margin,
            arx=arx,
        )


class FreeRun:
    """Step a model one sample at a time, feeding its own outputs back (guarded, see above).

    Parameters
    ----------
    model : NarxModel
        The model to run.
    clamp : bool
        Clamp every regressor to the training range before evaluation.
    y0 : array_like of shape (n_outputs,), optional
        Initial outputs; defaults to ``model.initial_outputs``.

    Attributes
    ----------
    extrapolating : bool
        Whether, in the last step, a regressor was outside the training range or the guard
        acted.
    guarded : bool
        Whether the guard changed a regressor or an output in the last step.
    guard_count : int
        Number of guarded steps since the last :meth:`reset`.

    Notes
    -----
    The state is the history of inputs and outputs over ``max_lag`` samples.  :meth:`step` takes
    the input held over the coming sample interval, ``u(k)``, and returns ``y(k + 1)``.  The first
    call fills the input history with its argument (inputs held before the start).  The history
    is kept in plain Python lists: an FMU calls :meth:`step` once per sample, and per-call numpy
    overhead on a handful of scalars would dominate its cost.
    """

    def __init__(self, model: NarxModel, *, clamp: bool = False, y0: Any = None) -> None:
        self.model = model
        st = model.structure
        self._n_u = len(st.inputs)
        self._n_y = len(st.outputs)
        self._lag = st.max_lag
        # Each term reads slot `lag - 1` of the input (True) or output (False) history.
        self._plan = tuple(
            (True, t.lag - 1, st.inputs.index(t.signal))
            if t.signal in st.inputs
            else (False, t.lag - 1, st.outputs.index(t.signal))
            for t in st.terms
        )
        # Combined terms: (term index, is_input, slot, column, gain) for every extra part.
        self._extra = tuple(
            (i, sig in st.inputs, lag - 1,
             st.inputs.index(sig) if sig in st.inputs else st.outputs.index(sig), gain)
            for i, t in enumerate(st.terms)
            for sig, lag, gain in t.plus
        )
        self._eval = canfis.Evaluator(model.params)
        # While a term of fed-back outputs only is outside its training range, the fed-back
        # outputs come from the ARX baseline (see the module docstring).
        self._arx = None if model.arx is None else canfis.Evaluator(model.arx)
        self._state_terms = tuple(
            i for i, t in enumerate(st.terms)
            if all(sig in st.outputs for sig, _, _ in t.parts())
        )
        self._fed_back = tuple(sorted({st.outputs.index(sig) for t in st.terms
                                       for sig, _, _ in t.parts() if sig in st.outputs}))
        self._yb = tuple(zip(*(b.tolist() for b in model.guard_bounds()[2:]), strict=True))
        self.clamp = bool(clamp)
        self.reset(y0)

    @property
    def clamp(self) -> bool:
        """Clamp regressors to the training range (else bound them by the guard)."""
        return self._clamp

    @clamp.setter
    def clamp(self, value: bool) -> None:
        self._clamp = bool(value)
        m = self.model
        xlo, xhi = (m.lower, m.upper) if self._clamp else m.guard_bounds()[:2]
        # Per term: the training range, then the bound applied beyond it.
        self._xb = tuple(zip(m.lower.tolist(), m.upper.tolist(), xlo.tolist(), xhi.tolist(),
                             strict=True))

    def reset(self, y0: Any = None) -> None:
        """Return to the initial state (outputs ``y0``, inputs not yet seen)."""
        y = self.model.initial_outputs if y0 is None else np.asarray(y0, dtype=float)
        if y.shape != (self._n_y,):
            raise ValueError(f"`y0` has shape {y.shape}, expected ({self._n_y},)")
        self._y = y.copy()
        self._uh: list[list[float]] = [[0.0] * self._n_u for _ in range(self._lag)]
        self._yh: list[list[float]] = [y.tolist() for _ in range(self._lag)]
        self._started = False
        self.extrapolating = False
        self.guarded = False
        self.guard_count = 0

    @property
    def outputs(self) -> np.ndarray:
        """Current outputs, shape (n_outputs,)."""
        return self._y

    def step(self, u: Any) -> np.ndarray:
        """Advance one sample holding input ``u`` (shape (n_inputs,)); return the new outputs.

        Sets :attr:`extrapolating` and :attr:`guarded`, and counts guarded steps.
        """
        uvals = [float(v) for v in u]
        if len(uvals) != self._n_u:
            raise ValueError(f"`u` has {len(uvals)} values, expected {self._n_u}")
        uh, yh = self._uh, self._yh
        if not self._started:
            uh[:] = [uvals] * self._lag
            self._started = True
        else:
            uh.pop()
            uh.insert(0, uvals)
        x = [uh[slot][j] if is_u else yh[slot][j] for is_u, slot, j in self._plan]
        for i, is_u, slot, j, gain in self._extra:
            x[i] += gain * (uh[slot][j] if is_u else yh[slot][j])
        outside = guarded = False
        x0 = x[:]
        for i, (lo, hi, blo, bhi) in enumerate(self._xb):
            v = x[i]
            if v < lo or v > hi:
                outside = True
                if v < blo:
                    x[i] = blo
                    guarded = guarded or not self._clamp
                elif v > bhi:
                    x[i] = bhi
                    guarded = guarded or not self._clamp
        y = self._eval(x)  # type: ignore[arg-type]  # a list fills the evaluator's buffer
        yl = y.tolist()
        if self._arx is not None:
            for i in self._state_terms:
                if not self._xb[i][2] <= x0[i] <= self._xb[i][3]:
                    ya = self._arx(x).tolist()  # type: ignore[arg-type]
                    for j in self._fed_back:
                        yl[j] = ya[j]
                    guarded = True
                    break
        prev = yh[0]
        for j, (lo, hi) in enumerate(self._yb):
            v = yl[j]
            if not lo <= v <= hi:
                guarded = True
                yl[j] = prev[j] if v != v else (lo if v < lo else hi)
        if guarded:
            y = np.array(yl)
            self.guard_count += 1
        yh.pop()
        yh.insert(0, yl)
        self._y = y
        self.guarded = guarded
        self.extrapolating = outside or guarded
        return y

    def get_state(self) -> list[float]:
        """The whole state as a list of floats (for FMU state save and serialisation)."""
        flat = [float(v) for v in self._y]
        for row in self._uh:
            flat.extend(row)
        for row in self._yh:
            flat.extend(row)
        return flat + [1.0 if self._started else 0.0, 1.0 if self.extrapolating else 0.0,
                       1.0 if self.guarded else 0.0, float(self.guard_count)]

    def set_state(self, state: Any) -> None:
        """Restore a state produced by :meth:`get_state`."""
        s = [float(v) for v in state]
        n_u, n_y, lag = self._n_u, self._n_y, self._lag
        size = n_y + lag * (n_u + n_y) + 4
        if len(s) != size:
            raise ValueError(f"state has {len(s)} values, expected {size}")
        if not all(math.isfinite(v) for v in s):
            raise ValueError("state contains NaN or inf")
        self._y = np.array(s[:n_y])
        pos = n_y
        self._uh = [s[pos + k * n_u : pos + (k + 1) * n_u] for k in range(lag)]
        pos += lag * n_u
        self._yh = [s[pos + k * n_y : pos + (k + 1) * n_y] for k in range(lag)]
        self._started = bool(s[-4])
        self.extrapolating = bool(s[-3])
        self.guarded = bool(s[-2])
        self.guard_count = int(s[-1])


def simulate(
    model: NarxModel, U: Any, *, y0: Any = None, clamp: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Free-run simulation over a whole input record (guarded, see the module docstring).

    Parameters
    ----------
    model : NarxModel
        The model.
    U : array_like of shape (n_samples, n_inputs)
        Inputs ``u(0) ... u(N-1)``.
    y0 : array_like of shape (n_outputs,), optional
        Outputs at sample 0; defaults to ``model.initial_outputs``.
    clamp : bool
        Clamp regressors to the training range.

    Returns
    -------
    Y : ndarray of shape (n_samples, n_outputs)
        ``Y[0] = y0``; ``Y[k]`` predicted from inputs up to ``k - 1``.
    extrapolating : ndarray of bool, shape (n_samples,)
        Whether a regressor was outside the training range, or the guard acted, when ``Y[k]``
        was computed.
    """
    Y, flags, _ = simulate_guarded(model, U, y0=y0, clamp=clamp)
    return Y, flags


def simulate_guarded(
    model: NarxModel, U: Any, *, y0: Any = None, clamp: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`simulate` that also returns where the guard acted.

    Returns
    -------
    Y, extrapolating : as :func:`simulate`
    guarded : ndarray of bool, shape (n_samples,)
        Whether the guard changed a regressor or an output when ``Y[k]`` was computed.
    """
    U = np.asarray(U, dtype=float)
    n_u = len(model.structure.inputs)
    if U.ndim != 2 or U.shape[1] != n_u:
        raise ValueError(f"`U` has shape {U.shape}, expected (n_samples, {n_u})")
    run = FreeRun(model, clamp=clamp, y0=y0)
    n = U.shape[0]
    Y = np.empty((n, len(model.structure.outputs)))
    flags = np.zeros(n, dtype=bool)
    guarded = np.zeros(n, dtype=bool)
    if n == 0:
        return Y, flags, guarded
    Y[0] = run.outputs
    if not model.structure.feeds_back:
        # Static map: evaluate the whole record at once (same arithmetic row by row).
        return _simulate_static(model, U, Y, flags, guarded, clamp)
    ulist = U.tolist()
    for k in range(1, n):
        Y[k] = run.step(ulist[k - 1])
        flags[k] = run.extrapolating
        guarded[k] = run.guarded
    return Y, flags, guarded


def _simulate_static(
    model: NarxModel, U: np.ndarray, Y: np.ndarray, flags: np.ndarray, guarded: np.ndarray,
    clamp: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    st = model.structure
    n = U.shape[0]
    cols = []
    for term in st.terms:
        col = np.zeros(n - 1)
        for sig, lag, gain in term.parts():
            k = np.arange(1, n) - lag
            col = col + gain * U[np.maximum(k, 0), st.inputs.index(sig)]
        cols.append(col)
    X = np.column_stack(cols)
    outside = np.any((model.lower > X) | (model.upper < X), axis=1)
    xlo, xhi, ylo, yhi = model.guard_bounds()
    if clamp:
        X = np.clip(X, model.lower, model.upper)
        hit = np.zeros(n - 1, dtype=bool)
    else:
        Xg = np.clip(X, xlo, xhi)
        hit = np.any(Xg != X, axis=1)
        X = Xg
    out = canfis.forward(model.params, X)
    bad = ~np.isfinite(out)
    Yg = np.clip(out, ylo, yhi)
    hit |= np.any((Yg != out) & ~bad, axis=1) | bad.any(axis=1)
    for row in np.flatnonzero(bad.any(axis=1)).tolist():  # hold the previous output (FreeRun)
        Yg[row] = np.where(bad[row], Y[0] if row == 0 else Yg[row - 1], Yg[row])
    Y[1:] = Yg
    flags[1:] = outside | hit
    guarded[1:] = hit
    return Y, flags, guarded
