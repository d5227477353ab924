"""Regressor structures of a NARX model: terms and the structure (numpy only: FMUs ship this file).

A term is ``signal(k - lag)``, optionally plus weighted other lagged signals; a structure lists
the inputs, the outputs and the terms in the order the CANFIS sees them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["Term", "NarxStructure"]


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
            scale = "" if abs(gain) == 1.0 else f"{abs(gain):.4g}*"
            text += f" {'-' if gain < 0 else '+'} {scale}{sig}(k-{lag})"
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
            twice = next(t for i, t in enumerate(self.terms) if t in self.terms[:i])
            raise ValueError(f"the regressor term `{twice.name}` appears twice")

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

