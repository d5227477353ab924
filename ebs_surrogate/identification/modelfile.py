"""Save and load the versioned JSON model file (no pickle; atomic writes; byte-stable output)."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from ..errors import FmuError, ModelFileError
from ..fileio import (
    DuplicateKey,
    atomic_write_text,
    check_document,
    parse_failure,
    unique_keys,
)
from ..runtime.narx import MODEL_FORMAT, MODEL_VERSION, NarxModel
from ..signals import unit_of
from ..units import conversion

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "save_model", "load_model", "dumps_model"]


def dumps_model(model: NarxModel) -> str:
    """Serialise a model to the text of its model file.

    The text is deterministic: keys keep the document order, floats use Python's shortest
    round-tripping repr, so the same model always gives the same bytes.

    Raises
    ------
    ModelFileError
        If the model has no ARX baseline or no output range: a version-3 file has both (the
        free-run guard uses them; training always gives them), and :func:`load_model` refuses
        a file without them.
    """
    missing = [what for what, absent in (("an ARX baseline (`arx`)", model.arx is None),
                                         ("an output range", model.output_lower is None))
               if absent]
    if missing:
        raise ModelFileError(f"model {model.name!r} lacks {' and '.join(missing)}; a "
                             f"version-{MODEL_VERSION} model file needs both (training gives "
                             "them)")
    return json.dumps(model.to_document(), indent=1, allow_nan=False, ensure_ascii=True) + "\n"


def save_model(model: NarxModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` to ``path`` atomically and return the path.

    Raises
    ------
    ModelFileError
        If the model lacks what a model file needs (:func:`dumps_model`); nothing is written.
    DataError
        If the directory cannot be written.
    """
    target = Path(path)
    atomic_write_text(target, dumps_model(model))
    return target


class NotANumber(ValueError):
    """A model file holds ``NaN``, ``Infinity`` or a number beyond the doubles (``1e400``)."""


class _Token:
    """What :func:`_parse` reads in place of such a number: its text."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text


def _parse(text: str) -> Any:
    """The JSON document of ``text``; a key twice in one object raises :class:`DuplicateKey`,
    ``NaN``, ``Infinity`` (not JSON) or a number that overflows a double (which ``json`` would
    read as infinity) :class:`NotANumber` naming the field of the first."""
    found: list[_Token] = []

    def constant(token: str) -> _Token:
        found.append(_Token(token))
        return found[-1]

    def number(token: str) -> float | _Token:
        value = float(token)
        return constant(token) if math.isinf(value) else value

    doc = json.loads(text, object_pairs_hook=unique_keys, parse_constant=constant,
                     parse_float=number)
    if not found:
        return doc
    where, token = _first_token(doc)
    what = ("not a number JSON allows" if token.text.lstrip("-") in ("NaN", "Infinity") else
            f"beyond the largest double ({sys.float_info.max:.4g})")
    raise NotANumber(f"`{where}` is {token.text}, {what}")


def _first_token(doc: Any) -> tuple[str, _Token]:
    """The field (``metrics.model_verdicts[0]``) of the first :class:`_Token` in ``doc``, in
    document order, and the token (no recursion: the document may nest deep)."""
    stack: list[tuple[str, Any]] = [("", doc)]
    while stack:
        where, node = stack.pop()
        if isinstance(node, _Token):
            return where or "(the document)", node
        if isinstance(node, dict):
            items = [(f"{where}.{k}" if where else str(k), v) for k, v in node.items()]
        elif isinstance(node, list):
            items = [(f"{where}[{k}]", v) for k, v in enumerate(node)]
        else:
            continue
        stack.extend(reversed(items))
    raise AssertionError("no token in the document")  # pragma: no cover - _parse found one


def load_model(path: str | os.PathLike[str]) -> NarxModel:
    """Read and check a model file (a UTF-8 byte order mark at its start is skipped).

    Raises
    ------
    ModelFileError
        One line naming the file and what is wrong: missing, not JSON (with line and column),
        nested too deeply, a key twice in one object, ``NaN``, ``Infinity`` or a number beyond
        the doubles (naming the field), another format or version, missing or
        unknown fields, wrong types, inconsistent shapes, implausible values
        (:meth:`~ebs_surrogate.runtime.model.NarxModel.from_document`).
    """
    source = Path(path)
    check_document(source, f"{source}", ModelFileError)
    try:
        text = source.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ModelFileError(f"{source}: model file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{source}: cannot read model file ({exc})") from None
    if not text.strip():
        raise ModelFileError(f"{source}: model file is empty")
    try:
        doc = _parse(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(
            f"{source}: not a valid model file (JSON error at line {exc.lineno} column "
            f"{exc.colno}: {exc.msg}; truncated?)"
        ) from None
    except RecursionError:
        raise ModelFileError(f"{source}: not a valid model file (JSON nested too deeply)") from None
    except DuplicateKey as exc:
        raise ModelFileError(f"{source}: not a valid model file (key {exc} appears twice in "
                             "one JSON object)") from None
    except NotANumber as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise ModelFileError(f"{source}: not a valid model file ({parse_failure(exc)})") from None
    try:
        model = NarxModel.from_document(doc)
    except (ValueError, TypeError, KeyError) as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    for signal, unit in model.units.items():
        house = unit_of(signal)
        try:
            if house:
                conversion(unit, house, variable=f"`units.{signal}`")
        except FmuError:
            raise ModelFileError(f"{source}: `units.{signal}` is `{unit}`, not a unit of "
                                 f"{signal} (in {house}, or one exactly convertible to it)"
                                 ) from None
    return model
