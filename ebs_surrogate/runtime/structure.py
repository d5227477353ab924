"""Regressor structures of a NARX model: terms and the structure (numpy only: FMUs ship this file).

A term is ``signal(k - lag)``, optionally plus weighted other lagged signals; a structure lists
the inputs, the outputs and the terms in the order the CANFIS sees them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["MAX_LAG", "Term", "NarxStructure", "text_fault"]

#: Largest lag, in samples, of any part of a term.  Training needs records longer than the
#: largest lag (and a free-run window longer still), and a free run, an FMU and its saved state
#: hold ``max_lag`` samples of every signal; 10 000 samples (10 s at 1 kHz) is far beyond any
#: dynamics here, while a lag from a damaged file could otherwise ask for gigabytes.
MAX_LAG = 10_000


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
    def from_dict(cls, doc: Any, where: str = "term") -> Term:
        """Inverse of :meth:`to_dict`, checking every key and type.

        Parameters
        ----------
        doc : dict
            ``{"signal": str, "lag": int, "plus": [{"signal", "lag", "gain"}, ...]}`` (``plus``
            optional).
        where : str
            Name of the term in messages, e.g. ``structure.terms[2]``.

        Raises
        ------
        ValueError
            Naming the field (``structure.terms[2].lag``) and what is wrong with it.
        """
        _check_keys(where, doc, ("signal", "lag"), ("plus",))
        plus_doc = doc.get("plus", [])
        if not isinstance(plus_doc, list):
            raise ValueError(f"`{where}.plus` must be a list of parts, got "
                             f"{type(plus_doc).__name__}")
        plus = []
        for k, part in enumerate(plus_doc):
            name = f"{where}.plus[{k}]"
            _check_keys(name, part, ("signal", "lag", "gain"), ())
            gain = part["gain"]
            if isinstance(gain, bool) or not isinstance(gain, int | float) \
                    or not math.isfinite(gain):
                raise ValueError(f"`{name}.gain` must be a finite number, got {gain!r}")
            plus.append((_signal(f"{name}.signal", part["signal"]),
                         _lag(f"{name}.lag", part["lag"]), float(gain)))
        return cls(_signal(f"{where}.signal", doc["signal"]), _lag(f"{where}.lag", doc["lag"]),
                   tuple(plus))


def _check_keys(where: str, doc: Any, required: tuple[str, ...],
                optional: tuple[str, ...]) -> None:
    """Refuse a non-object ``doc``, a missing required key and any key not listed."""
    if not isinstance(doc, dict):
        raise ValueError(f"`{where}` must be a JSON object, got {type(doc).__name__}")
    missing = [k for k in required if k not in doc]
    if missing:
        raise ValueError(f"`{where}` misses {', '.join(f'`{k}`' for k in missing)}")
    unknown = sorted(set(doc) - set(required) - set(optional))
    if unknown:
        raise ValueError(f"`{where}` has unknown key(s) {', '.join(map(repr, unknown))}")


def _signal(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"`{where}` must be a non-empty string, got {value!r}")
    fault = text_fault(value)
    if fault is not None:  # a signal names an FMU variable
        raise ValueError(f"`{where}` contains {fault}")
    return value


def text_fault(value: str, *, lines: bool = False) -> str | None:
    """What keeps ``value`` from being text that UTF-8 and an FMU's model description (XML 1.0)
    can hold, in words (``"the control character '\\x07'"``), or ``None`` if nothing does.

    Refused: control characters (tab and line breaks allowed with ``lines``), lone surrogates
    (a JSON escape such as ``\\ud800``: no UTF-8 encodes them) and U+FFFE / U+FFFF (not XML 1.0
    characters).
    """
    allowed = "\t\n\r" if lines else ""
    for c in value:
        code = ord(c)
        if (code < 32 or 127 <= code < 160) and c not in allowed:
            return f"the control character {c!r}"
        if 0xD800 <= code <= 0xDFFF:
            return f"the lone surrogate {c!r}, which is not text UTF-8 can encode"
        if code in (0xFFFE, 0xFFFF):
            return f"the character {c!r}, which XML 1.0 (an FMU's model description) does not allow"
    return None


def _lag(where: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_LAG:
        raise ValueError(f"`{where}` must be an integer from 1 to {MAX_LAG} (samples), "
                         f"got {value!r}")
    return value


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
                if lag > MAX_LAG:
                    raise ValueError(f"term `{sig}` has lag {lag}; lags must be at most "
                                     f"{MAX_LAG} samples")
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
    def from_dict(cls, doc: Any, where: str = "structure") -> NarxStructure:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` naming the field at fault."""
        _check_keys(where, doc, ("inputs", "outputs", "terms"), ())
        names: dict[str, tuple[str, ...]] = {}
        for key in ("inputs", "outputs"):
            seq = doc[key]
            if not isinstance(seq, list):
                raise ValueError(f"`{where}.{key}` must be a list of signal names, got "
                                 f"{type(seq).__name__}")
            names[key] = tuple(_signal(f"{where}.{key}[{i}]", v) for i, v in enumerate(seq))
        terms = doc["terms"]
        if not isinstance(terms, list):
            raise ValueError(f"`{where}.terms` must be a list of terms, got "
                             f"{type(terms).__name__}")
        parsed = tuple(Term.from_dict(t, f"{where}.terms[{i}]") for i, t in enumerate(terms))
        try:
            return cls(names["inputs"], names["outputs"], parsed)
        except ValueError as exc:
            raise ValueError(f"`{where}`: {exc}") from None
