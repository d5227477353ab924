"""Save and load the versioned JSON model file (no pickle; atomic writes; byte-stable output)."""

from __future__ import annotations

import json
import os
from pathlib import Path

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


def load_model(path: str | os.PathLike[str]) -> NarxModel:
    """Read and check a model file.

    Raises
    ------
    ModelFileError
        One line naming the file and what is wrong: missing, not JSON (with line and column),
        nested too deeply, a key twice in one object, another format or version, missing or
        unknown fields, wrong types, inconsistent shapes, implausible values
        (:meth:`~ebs_surrogate.runtime.model.NarxModel.from_document`).
    """
    source = Path(path)
    check_document(source, f"{source}", ModelFileError)
    try:
        text = source.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelFileError(f"{source}: model file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{source}: cannot read model file ({exc})") from None
    if not text.strip():
        raise ModelFileError(f"{source}: model file is empty")
    try:
        doc = json.loads(text, object_pairs_hook=unique_keys)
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
