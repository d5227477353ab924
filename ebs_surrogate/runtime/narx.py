"""The guarded free run of a NARX model (numpy only: the FMU ships this file).

A model predicts the outputs at sample ``k`` from regressor terms ``signal(k - lag)``: inputs with
``lag >= 1`` (the paper's one-sample output delay: ``O(k)`` is compared with ``R(k + 1)``) and
fed-back outputs with ``lag >= 1``.  In free run the fed-back outputs are the model's own
predictions.  Before the first sample, inputs are held at their first value and outputs at the
initial outputs ``y0``.

The free-run guard
------------------
A first-order TSK model extrapolates linearly, and a free run feeds its own outputs back, so one
excursion outside the training data can grow without bound.  Every free run here (``predict``,
``evaluate``, ``CanfisRegressor``, the closed loop, the FMU, and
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

After the guard, an output with *limits* (``model.output_limits``: a saturation estimated in
training, e.g. a chamber pressure that cannot fall below its cavitation pressure) is held at
its limit, and a fed-back output is fed back as held.  The limits are part of the model, not
of the guard: a sample they hold is not guarded.  :meth:`NarxModel.limited_samples` finds the
samples they held.

A sample where 1, 2 or 3 changed a value is *guarded*: it is counted (:attr:`FreeRun.guard_count`,
``guarded_samples`` in the metrics) and flagged as extrapolating.  Inside the widened ranges the
guard never acts, so a model that stays near its data runs exactly as trained.

The structure (:mod:`.structure`) and the model document (:mod:`.model`) live in their own
modules; their names are re-exported here, so ``runtime.narx`` is the one import a user needs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import canfis
from .document import MODEL_FORMAT, MODEL_VERSION
from .model import GUARD_MARGIN, RUNAWAY_SPANS, STATE_MARGIN, NarxModel
from .structure import NarxStructure, Term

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
    overhead on a handful of scalars would dominate its cost.  A sample where the guard has
    nothing to do (every regressor inside its training range, every output inside its bounds)
    takes a function generated from the model's constants (:func:`_inside_source`); it does the
    same arithmetic as the general path, which runs everywhere else.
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
        lim = model.output_limits
        self._limits = () if lim is None else tuple(
            (j, lo, hi) for j, (lo, hi) in enumerate(zip(lim[0].tolist(), lim[1].tolist(),
                                                         strict=True))
            if lo > -math.inf or hi < math.inf
        )
        self._inside = _compiled(_inside_source(
            self._plan, self._extra,
            list(zip(model.lower.tolist(), model.upper.tolist(), strict=True)),
            self._yb, self._limits), self._eval.sample_function)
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
        self._y: list[float] = y.tolist()
        self._uh: list[list[float]] = [[0.0] * self._n_u for _ in range(self._lag)]
        self._yh: list[list[float]] = [y.tolist() for _ in range(self._lag)]
        self._started = False
        self.extrapolating = False
        self.guarded = False
        self.guard_count = 0

    @property
    def outputs(self) -> np.ndarray:
        """Current outputs, shape (n_outputs,) (a new array at every access)."""
        return np.array(self._y)

    def step(self, u: Any) -> np.ndarray:
        """Advance one sample holding input ``u`` (shape (n_inputs,)); return the new outputs.

        Sets :attr:`extrapolating` and :attr:`guarded`, and counts guarded steps.
        """
        uvals = [float(v) for v in u]
        if len(uvals) != self._n_u:
            raise ValueError(f"`u` has {len(uvals)} values, expected {self._n_u}")
        return np.array(self.step_values(uvals))

    def step_values(self, u: list[float]) -> list[float]:
        """:meth:`step` for a list of ``n_inputs`` floats, unchecked; returns a new list.

        The per-sample call of the FMU and of :func:`simulate`: it skips the conversion and
        the length check of :meth:`step` and the array around the result.  ``u`` is kept in
        the input history: do not change it afterwards.
        """
        uh, yh = self._uh, self._yh
        if not self._started:
            uh[:] = [u] * self._lag
            self._started = True
        else:
            uh.pop()
            uh.insert(0, u)
        inside = self._inside
        if inside is not None:
            y = inside(uh, yh)
            if y is not None:  # inside the training range: nothing for the guard to do
                yh.pop()
                yh.insert(0, y)
                self._y = y
                self.guarded = self.extrapolating = False
                return y[:]
        x = [uh[slot][j] if is_u else yh[slot][j] for is_u, slot, j in self._plan]
        for i, is_u, slot, j, gain in self._extra:
            x[i] += gain * (uh[slot][j] if is_u else yh[slot][j])
        outside = guarded = False
        x0 = x
        for i, (lo, hi, blo, bhi) in enumerate(self._xb):
            v = x[i]
            if v < lo or v > hi:
                if not outside:
                    outside, x = True, x[:]  # keep the unbounded regressors in x0
                if v < blo:
                    x[i] = blo
                    guarded = guarded or not self._clamp
                elif v > bhi:
                    x[i] = bhi
                    guarded = guarded or not self._clamp
        y = self._eval.values(x)
        if outside and self._arx is not None:
            for i in self._state_terms:
                if not self._xb[i][2] <= x0[i] <= self._xb[i][3]:
                    ya = self._arx.values(x)
                    for j in self._fed_back:
                        y[j] = ya[j]
                    guarded = True
                    break
        prev = yh[0]
        for j, (lo, hi) in enumerate(self._yb):
            v = y[j]
            if not lo <= v <= hi:
                guarded = True
                y[j] = prev[j] if v != v else (lo if v < lo else hi)
        if guarded:
            self.guard_count += 1
        for j, lo, hi in self._limits:
            v = y[j]
            if v < lo:
                y[j] = lo
            elif v > hi:
                y[j] = hi
        yh.pop()
        yh.insert(0, y)
        self._y = y
        self.guarded = guarded
        self.extrapolating = outside or guarded
        return y[:]

    def resume(self, inputs: Any, outputs: Any) -> None:
        """Continue a run whose last inputs and outputs are known (guard count restarts at 0).

        Parameters
        ----------
        inputs : array_like of shape (max_lag, n_inputs)
            The inputs of the last ``max_lag`` steps taken, newest first (``u(k - 2)``, ...
            when the next :meth:`step` takes ``u(k - 1)``).
        outputs : array_like of shape (max_lag, n_outputs)
            The outputs of those steps, newest first (``y(k - 1)``, ...).
        """
        uh = np.asarray(inputs, dtype=float).reshape(self._lag, self._n_u)
        yh = np.asarray(outputs, dtype=float).reshape(self._lag, self._n_y)
        self.set_state(yh[0].tolist() + uh.ravel().tolist() + yh.ravel().tolist()
                       + [1.0, 0.0, 0.0, 0.0])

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
        self._y = s[:n_y]
        pos = n_y
        self._uh = [s[pos + k * n_u : pos + (k + 1) * n_u] for k in range(lag)]
        pos += lag * n_u
        self._yh = [s[pos + k * n_y : pos + (k + 1) * n_y] for k in range(lag)]
        self._started = bool(s[-4])
        self.extrapolating = bool(s[-3])
        self.guarded = bool(s[-2])
        self.guard_count = int(s[-1])


def _inside_source(
    plan: tuple[tuple[bool, int, int], ...],
    extra: tuple[tuple[int, bool, int, int, float], ...],
    ranges: list[tuple[float, float]],
    out_bounds: tuple[tuple[float, float], ...],
    limits: tuple[tuple[int, float, float], ...],
) -> str | None:
    """Source of ``g(uh, yh) -> list | None``: :meth:`FreeRun.step_values` where no guard acts.

    The generated function assembles the regressors from the histories with the arithmetic of
    :meth:`FreeRun.step_values` (every constant inlined as the ``repr`` of a finite float),
    returns None as soon as a regressor is outside its training range (or NaN), evaluates the
    CANFIS with ``f`` (None from ``f`` is passed on), returns None when an output is outside
    its guard bounds, and otherwise applies the output limits and returns the outputs.  None
    means: take the general path, which then does the same arithmetic and the guard.  No
    source (None) when a bound is not finite.
    """
    if not all(math.isfinite(v) for pair in ranges + list(out_bounds) for v in pair):
        return None
    hist = ("yh", "uh")
    lines = ["def g(uh, yh):"]
    lines += [f"    x{i} = {hist[is_u]}[{slot}][{j}]" for i, (is_u, slot, j) in enumerate(plan)]
    lines += [f"    x{i} += {gain!r} * {hist[is_u]}[{slot}][{j}]"
              for i, is_u, slot, j, gain in extra]
    lines.append("    if not (" + " and ".join(f"{lo!r} <= x{i} <= {hi!r}"
                                              for i, (lo, hi) in enumerate(ranges)) + "):")
    lines.append("        return None")
    lines.append(f"    y = f([{', '.join(f'x{i}' for i in range(len(ranges)))}])")
    lines.append("    if y is None or not (" + " and ".join(
        f"{lo!r} <= y[{j}] <= {hi!r}" for j, (lo, hi) in enumerate(out_bounds)) + "):")
    lines.append("        return None")
    for j, lo, hi in limits:  # at least one side is finite (FreeRun keeps no others)
        if lo > -math.inf:
            lines += [f"    if y[{j}] < {lo!r}:", f"        y[{j}] = {lo!r}"]
        if hi < math.inf:
            lines += [f"    if y[{j}] > {hi!r}:", f"        y[{j}] = {hi!r}"]
    lines.append("    return y")
    return "\n".join(lines) + "\n"


def _compiled(source: str | None, f: Any) -> Any:
    """:func:`_inside_source`'s function compiled with ``f`` as its CANFIS (None: no source).

    As :class:`canfis.Evaluator`'s straight line: no builtins, and the function lands in a
    locals mapping (no reference cycle).
    """
    if source is None:
        return None
    local: dict[str, Any] = {}
    exec(compile(source, "<free run inside the data>", "exec"),  # noqa: S102
         {"f": f, "__builtins__": {}}, local)
    return local["g"]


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
    step = run.step_values
    for k in range(1, n):
        Y[k] = step(ulist[k - 1])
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
    if model.output_limits is not None:
        Yg = np.clip(Yg, *model.output_limits)
    Y[1:] = Yg
    flags[1:] = outside | hit
    guarded[1:] = hit
    return Y, flags, guarded

