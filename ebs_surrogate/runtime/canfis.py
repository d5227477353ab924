"""CANFIS model maths: Gaussian grid-partition premises, first-order TSK consequents, Jacobians.

This module is shipped inside the FMU, so it imports only :mod:`numpy` and the standard
library (:mod:`math`, :mod:`collections.abc`, :mod:`dataclasses`, :mod:`typing`).

Model
-----
``d`` inputs, ``n_i`` Gaussian membership functions (MFs) on input ``i``::

    mu_ik(u) = exp(-0.5 ((u - c_ik) / s_ik)^2),      s_ik = exp(l_ik)

Grid partition: one rule per combination ``(k_1, ..., k_d)``, ``R = prod(n_i)`` rules in C order
(the last input varies fastest). Firing strength and normalised firing strength::

    log W_r = sum_i log mu_{i, k_i(r)}(u_i),        wbar_r = W_r / sum_q W_q

``wbar`` is computed as ``exp(log W_r - logsumexp(log W))``, so it is finite, sums to one and is
never all-zero, however far ``u`` is from every centre. First-order Takagi-Sugeno consequents per
rule *and per output* (CANFIS)::

    C_rj = sum_i p_rij u_i + r_rj,         O_j = sum_r wbar_r C_rj

In matrix form ``O = M theta`` with the design matrix ``M = [wbar_r * [u, 1]]_r`` of shape
``(N, R (d + 1))`` (paper eq. 5-6) and ``theta = consequents.reshape(R (d + 1), m)``.

Antecedent vector
-----------------
``V = (c_11, ..., c_1n_1, c_21, ..., c_dn_d, l_11, ..., l_dn_d)``: all centres, then all
log-widths, ``P = 2 sum(n_i)`` values.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Premises",
    "CanfisParams",
    "Evaluator",
    "log_membership",
    "normalized_firing",
    "forward",
    "rule_grid",
]

FloatArray = NDArray[np.float64]


class HasPremises(Protocol):
    """Anything carrying the antecedent part of a CANFIS model."""

    @property
    def n_mfs(self) -> tuple[int, ...]: ...

    @property
    def centers(self) -> tuple[FloatArray, ...]: ...

    @property
    def log_widths(self) -> tuple[FloatArray, ...]: ...


def _as_vector(name: str, i: int, value: Any, n: int) -> FloatArray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"`{name}[{i}]` has shape {arr.shape}, expected ({n},)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}[{i}]` contains NaN or inf")
    arr.setflags(write=False)
    return arr


def _check_premises(obj: Any) -> None:
    n_mfs = tuple(obj.n_mfs)
    if len(n_mfs) == 0:
        raise ValueError("`n_mfs` must name at least one input")
    for i, n in enumerate(n_mfs):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"`n_mfs[{i}]` must be an integer >= 1, got {n!r}")
    n_mfs = tuple(int(n) for n in n_mfs)
    object.__setattr__(obj, "n_mfs", n_mfs)
    for name in ("centers", "log_widths"):
        seq = tuple(getattr(obj, name))
        if len(seq) != len(n_mfs):
            raise ValueError(
                f"`{name}` has {len(seq)} arrays, expected {len(n_mfs)} (one per input)"
            )
        object.__setattr__(
            obj, name, tuple(_as_vector(name, i, v, n) for i, (v, n) in enumerate(zip(
                seq, n_mfs, strict=True)))
        )


@dataclass(frozen=True)
class Premises:
    """Antecedent (premise) part of a CANFIS model.

    Parameters
    ----------
    n_mfs : tuple of int, length d
        Number of Gaussian MFs on each input (each >= 1).
    centers : tuple of d arrays, shapes (n_i,)
        MF centres ``c_ik`` in input units.
    log_widths : tuple of d arrays, shapes (n_i,)
        Natural log of the MF widths ``s_ik`` (input units).
    """

    n_mfs: tuple[int, ...]
    centers: tuple[FloatArray, ...]
    log_widths: tuple[FloatArray, ...]

    def __post_init__(self) -> None:
        _check_premises(self)

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``d``."""
        return len(self.n_mfs)

    @property
    def n_rules(self) -> int:
        """Number of rules ``R = prod(n_i)``."""
        return math.prod(self.n_mfs)


@dataclass(frozen=True)
class CanfisParams:
    """All parameters of a CANFIS model.

    Parameters
    ----------
    n_mfs : tuple of int, length d
        Number of Gaussian MFs on each input (each >= 1).
    centers : tuple of d arrays, shapes (n_i,)
        MF centres in input units.
    log_widths : tuple of d arrays, shapes (n_i,)
        Natural log of the MF widths.
    consequents : ndarray, shape (R, d + 1, m)
        For each rule ``r`` and output ``j``: ``consequents[r, :d, j]`` are the input
        coefficients ``p_rij`` and ``consequents[r, d, j]`` the constant ``r_rj``.
    """

    n_mfs: tuple[int, ...]
    centers: tuple[FloatArray, ...]
    log_widths: tuple[FloatArray, ...]
    consequents: FloatArray

    def __post_init__(self) -> None:
        _check_premises(self)
        cons = np.array(self.consequents, dtype=np.float64)
        d = len(self.n_mfs)
        r = math.prod(self.n_mfs)
        if cons.ndim != 3 or cons.shape[:2] != (r, d + 1) or cons.shape[2] < 1:
            m = cons.shape[2] if cons.ndim == 3 else "m"
            raise ValueError(
                f"`consequents` has shape {cons.shape}, expected ({r}, {d + 1}, {m})"
            )
        if not np.all(np.isfinite(cons)):
            raise ValueError("`consequents` contains NaN or inf")
        cons.setflags(write=False)
        object.__setattr__(self, "consequents", cons)

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``d``."""
        return len(self.n_mfs)

    @property
    def n_outputs(self) -> int:
        """Number of outputs ``m``."""
        return int(self.consequents.shape[2])

    @property
    def n_rules(self) -> int:
        """Number of rules ``R = prod(n_i)``."""
        return math.prod(self.n_mfs)

    @property
    def premises(self) -> Premises:
        """The antecedent part as a :class:`Premises`."""
        return Premises(self.n_mfs, self.centers, self.log_widths)


def _check_x(prem: HasPremises, X: Any) -> FloatArray:
    X = np.asarray(X, dtype=np.float64)
    d = len(prem.n_mfs)
    if X.ndim != 2 or X.shape[1] != d:
        raise ValueError(f"`X` has shape {X.shape}, expected (N, {d})")
    return X


def log_membership(prem: HasPremises, X: FloatArray) -> tuple[FloatArray, ...]:
    """Log membership degrees ``log mu_ik(x_i) = -0.5 ((x_i - c_ik) / s_ik)^2``.

    Parameters
    ----------
    prem : Premises or CanfisParams
    X : ndarray, shape (N, d)

    Returns
    -------
    tuple of d arrays, shapes (N, n_i)
    """
    X = _check_x(prem, X)
    out = []
    for i in range(len(prem.n_mfs)):
        z = (X[:, i : i + 1] - prem.centers[i]) * np.exp(-prem.log_widths[i])
        out.append(-0.5 * z * z)
    return tuple(out)


def _log_firing(prem: HasPremises, X: FloatArray) -> FloatArray:
    """Unnormalised log firing ``log W`` of shape (N, R), built by broadcasting on the grid."""
    logmu = log_membership(prem, X)
    n = X.shape[0]
    acc = logmu[0]
    for lm in logmu[1:]:
        acc = (acc[:, :, None] + lm[:, None, :]).reshape(n, -1)
    return acc


def normalized_firing(prem: HasPremises, X: FloatArray) -> FloatArray:
    """Normalised firing strengths ``wbar_r = W_r / sum_q W_q``, via log-sum-exp.

    Parameters
    ----------
    prem : Premises or CanfisParams
    X : ndarray, shape (N, d)

    Returns
    -------
    ndarray, shape (N, R)
        Rows sum to one (to rounding); finite and never all-zero, even far from every centre.
    """
    logw = _log_firing(prem, X)
    logw -= logw.max(axis=1, keepdims=True)
    w = np.exp(logw)
    w /= w.sum(axis=1, keepdims=True)
    return w


def _rule_outputs(params: CanfisParams, X: FloatArray) -> FloatArray:
    """Rule consequent values ``C[n, j, r]`` of shape (N, m, R)."""
    d, m, r = params.n_inputs, params.n_outputs, params.n_rules
    theta = params.consequents  # (R, d+1, m)
    c = X @ theta[:, :d, :].transpose(1, 2, 0).reshape(d, m * r)
    c = c.reshape(X.shape[0], m, r)
    c += theta[:, d, :].T
    return c


def forward(params: CanfisParams, X: FloatArray) -> FloatArray:
    """Model outputs ``O_j = sum_r wbar_r C_rj``.

    Parameters
    ----------
    params : CanfisParams
    X : ndarray, shape (N, d)

    Returns
    -------
    ndarray, shape (N, m)
    """
    X = _check_x(params, X)
    w = normalized_firing(params, X)
    c = _rule_outputs(params, X)
    return np.einsum("nr,njr->nj", w, c)


def rule_grid(n_mfs: tuple[int, ...]) -> np.ndarray:
    """``G[i, r]``: the MF of input ``i`` that rule ``r`` uses; shape (d, R), rules in C order.

    Worked out digit by digit (the last input's MF the fastest), as ``np.indices`` orders them:
    ``np.indices`` takes at most 63 inputs (an array of d + 1 dimensions), a model any number.
    """
    grid = np.empty((len(n_mfs), math.prod(n_mfs)), dtype=np.intp)
    rule = np.arange(grid.shape[1])
    for i in range(len(n_mfs) - 1, -1, -1):
        rule, grid[i] = np.divmod(rule, n_mfs[i])
    return grid


def _rule_mf_indicator(n_mfs: tuple[int, ...]) -> FloatArray:
    """``S[r, off_i + k] = 1`` if rule ``r`` uses MF ``k`` of input ``i``; shape (R, sum n_i)."""
    grid = rule_grid(n_mfs)
    offsets = np.concatenate([[0], np.cumsum(n_mfs)[:-1]])
    s = np.zeros((grid.shape[1], sum(n_mfs)))
    rows = np.arange(grid.shape[1])
    for i in range(len(n_mfs)):
        s[rows, offsets[i] + grid[i]] = 1.0
    return s


#: Largest model, in consequent coefficients ``R m (d + 1)``, that :class:`Evaluator` runs as
#: straight-line Python.  A sample there costs about 75 ns per coefficient; the numpy path's
#: ten array calls cost 14-26 us whatever the size, so the two meet between 250 and 400
#: coefficients (``benchmarks/bench_evaluator.py``).  The actuator's default model has 120.
STRAIGHT_LINE_LIMIT = 320


def _straight_line_source(params: CanfisParams) -> str | None:
    """Source of ``f(x) -> list | None``: one sample of ``params`` as straight-line Python.

    Every constant is a ``repr`` of a finite float (so the source is plain arithmetic on
    ``x`` and ``exp``); ``None`` is returned when the sum of firing strengths is below
    ``1e-12`` (the caller then takes the log-sum-exp path), or instead of a source when a
    folded constant is not finite.
    """
    d, m, r = params.n_inputs, params.n_outputs, params.n_rules
    theta = params.consequents.tolist()  # [r][i][j]
    names = [f"x{i}" for i in range(d)]
    lines = ["def f(x):", f"    {', '.join(names)}, = x"]

    def lin(rule: int, j: int) -> str:
        row = theta[rule]
        return " + ".join([f"{row[i][j]!r} * x{i}" for i in range(d)] + [repr(row[d][j])])

    if r == 1:  # the ARX baseline: linear, the normalised firing is 1
        lines.append(f"    return [{', '.join(lin(0, j) for j in range(m))}]")
        return "\n".join(lines) + "\n"
    consts: list[float] = []
    for i in range(d):
        centres = params.centers[i].tolist()
        inv_s = np.exp(-params.log_widths[i]).tolist()
        if len(centres) == 1:  # one MF: a common factor of every rule, it cancels
            continue
        for k, (c, a) in enumerate(zip(centres, inv_s, strict=True)):
            h = -0.5 * a * a  # mu = exp(-0.5 ((x - c) / s)^2) = exp(h (x - c)^2)
            consts += [c, h]
            lines.append(f"    z = x{i} - {c!r}")
            lines.append(f"    m{i}_{k} = exp({h!r} * z * z)")
    if not all(math.isfinite(v) for v in consts):
        return None
    grid = rule_grid(params.n_mfs).T.tolist()  # rule -> MF per input
    for rule, ks in enumerate(grid):
        factors = [f"m{i}_{k}" for i, k in enumerate(ks) if params.n_mfs[i] > 1]
        lines.append(f"    w{rule} = {' * '.join(factors)}")
    lines.append("    s = " + " + ".join(f"w{rule}" for rule in range(r)))
    lines.append("    if not s >= 1e-12:")
    lines.append("        return None")
    for j in range(m):  # one statement per rule: long sums would nest deep in the compiler
        lines.append(f"    n{j} = w0 * ({lin(0, j)})")
        lines += [f"    n{j} += w{rule} * ({lin(rule, j)})" for rule in range(1, r)]
    lines.append(f"    return [{', '.join(f'n{j} / s' for j in range(m))}]")
    return "\n".join(lines) + "\n"


def _straight_line_function(params: CanfisParams) -> Callable[[Any], list[float] | None] | None:
    """:func:`_straight_line_source` compiled (whatever the model's size), or None.

    The function lands in a locals mapping, not in its own globals: no reference cycle to wait
    for the garbage collector (an FMU instance frees it on fmi2FreeInstance), and no builtins:
    the source is arithmetic and ``exp`` only.
    """
    source = _straight_line_source(params)
    if source is None:
        return None
    local: dict[str, Any] = {}
    exec(compile(source, "<canfis straight line>", "exec"),  # noqa: S102
         {"exp": math.exp, "__builtins__": {}}, local)
    return local["f"]


class Evaluator:
    """Fast single-sample CANFIS evaluation (for the free run's per-sample call).

    Small models (at most :data:`STRAIGHT_LINE_LIMIT` consequent coefficients) are evaluated
    by straight-line Python generated from the parameters when the evaluator is built: one
    ``exp`` per membership function, one product per rule, one multiply-add per coefficient,
    all constants inlined.  For a handful of scalars this is three times faster than numpy,
    whose every call costs 1-3 us.  Larger models take the numpy path.  With
    ``x1 = [x, 1]``::

        z    = x1 @ A                    (A = [selection / s; -c / s]; shape (sum n_i,))
        logW = (z * z) @ G               (G = -0.5 * rule-selection; shape (R,))
        e    = exp(logW)                 (logW <= 0: never overflows)
        T    = e @ Theta                 (Theta: (d + 1, R, m + 1), consequents + a ones column)
        t    = x1 @ T                    (shape (m + 1,): numerators, then sum(e))
        out  = t[:m] / t[m]

    Folding ``sum(e)`` into the consequent product saves the max-shift and the separate sum of
    :func:`normalized_firing`.  When ``sum(e) < 1e-12`` (every rule nearly or completely
    underflowed, e.g. far outside the data) both paths apply the log-sum-exp shift, so the
    result stays finite and agrees with :func:`forward` to rounding.

    Parameters
    ----------
    params : CanfisParams
    """

    __slots__ = ("_a", "_g", "_theta", "_x1", "_m", "_linear", "_straight")

    def __init__(self, params: CanfisParams) -> None:
        d, m, r = params.n_inputs, params.n_outputs, params.n_rules
        n_tot = sum(params.n_mfs)
        idx = np.repeat(np.arange(d), params.n_mfs)
        inv_s = np.exp(-np.concatenate(params.log_widths))
        a = np.zeros((d + 1, n_tot))
        a[idx, np.arange(n_tot)] = inv_s
        a[d] = -np.concatenate(params.centers) * inv_s
        theta = np.zeros((d + 1, r, m + 1))
        theta[:, :, :m] = params.consequents.transpose(1, 0, 2)
        theta[d, :, m] = 1.0
        self._a = a
        self._g = -0.5 * _rule_mf_indicator(params.n_mfs).T
        self._theta = theta
        self._x1 = np.ones(d + 1)
        self._m = m
        # A one-rule model (the ARX baseline) is linear: skip the firing altogether.
        self._linear = theta[:, 0, :m].copy() if r == 1 else None
        self._straight = (_straight_line_function(params)
                          if r * m * (d + 1) <= STRAIGHT_LINE_LIMIT else None)

    def __call__(self, x: Any) -> FloatArray:
        """Evaluate one sample.

        Parameters
        ----------
        x : sequence of float or ndarray, shape (d,)

        Returns
        -------
        ndarray, shape (m,)
        """
        return np.array(self.values(x))

    @property
    def sample_function(self) -> Callable[[Any], list[float] | None]:
        """The fastest ``f(x) -> list | None`` of one sample; None: call :meth:`values`.

        The straight-line function where there is one (it answers None where the firing
        underflows), else :meth:`values` itself (never None).
        """
        return self._straight if self._straight is not None else self.values

    def values(self, x: Any) -> list[float]:
        """:meth:`__call__` as a list of floats (what a free run feeds back)."""
        if self._straight is not None:
            out = self._straight(x)
            if out is not None:
                return out
        return self._numpy(x).tolist()

    def _numpy(self, x: Any) -> FloatArray:
        x1 = self._x1
        x1[:-1] = x
        if self._linear is not None:  # one rule: the normalised firing is 1
            return x1 @ self._linear
        z = x1 @ self._a
        logw = (z * z) @ self._g
        t = x1 @ (np.exp(logw) @ self._theta)
        m = self._m
        if not t[m] >= 1e-12:  # near-total underflow: shift by max(logW) (log-sum-exp)
            t = x1 @ (np.exp(logw - logw.max()) @ self._theta)
        return t[:m] / t[m]
