"""Atomic file writes: write to a temporary file next to the target, then rename."""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import FrameType
from typing import IO, Any, cast

from .errors import DataError, EbsError

__all__ = [
    "atomic_write_text",
    "atomic_write_bytes",
    "atomic_open",
    "atomic_write_texts",
    "ensure_writable_dir",
    "check_writable_dir",
    "read_toml",
    "read_json",
    "check_document",
    "MAX_DOCUMENT_BYTES",
    "DuplicateKey",
    "unique_keys",
    "parse_failure",
    "current_umask",
    "removing_new_folders",
    "TEMPORARY_DIRS",
]

#: Largest JSON or TOML file read (model, manifest, baseline, scenario, controller, plant map).
#: A model of the largest structure allowed (4096 rules) is a few megabytes.
MAX_DOCUMENT_BYTES = 256 * 2**20

#: Temporary folders of this process, removed by their owners' cleanup (unpacked FMUs, the
#: physics plant FMU); a process that has to end at once, skipping that cleanup (``os._exit``
#: after a run's ``--timeout``), removes them first.
TEMPORARY_DIRS: set[str] = set()


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[str] | IO[bytes]]:
    """Open a temporary file beside ``path``; rename it onto ``path`` only if the block succeeds.

    A symbolic link is followed: the file it points to is replaced, the link stays.  A target
    that exists and is not a regular file (``/dev/null``, a FIFO) is written in place, since
    renaming onto it would replace the device with a file.  A replaced file keeps its
    permissions; a new one gets ``0o666`` less the umask.

    Parameters
    ----------
    path : path-like
        Final file name.
    mode : {"w", "wb"}
        Text or binary mode.

    Raises
    ------
    DataError
        If the directory of ``path`` does not exist or is not writable, or writing fails
        (a full disk), naming ``path``.
    """
    target, st = _write_target(path, regular_only=False)
    encoding = None if "b" in mode else "utf-8"
    newline = None if "b" in mode else "\n"
    if st is not None and not stat.S_ISREG(st.st_mode):
        try:
            with open(target, mode, encoding=encoding, newline=newline) as fh:
                yield fh
        except OSError as exc:
            if exc.filename is not None:
                raise
            raise DataError(f"cannot write {path}: {exc.strerror or exc}") from None
        return
    fd, tmp = _temp_beside(target)
    try:
        with os.fdopen(fd, mode, encoding=encoding, newline=newline) as fh:
            yield fh
        os.chmod(tmp, _mode_for(st))
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:  # the write itself failed
            raise DataError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise


def atomic_write_texts(texts: Mapping[Path, str]) -> None:
    """Write several UTF-8 text files as one set: all of them, or none.

    Every target is checked before anything is written; each text is then written to a
    temporary file beside its target, and only once all are written are they renamed into
    place, in the order given (put a manifest last, so that it never describes files that are
    not there yet).  A failure or an interrupt before that removes the temporary files and
    leaves every target as it was; SIGINT and SIGTERM wait while the files are renamed.
    Links are followed and permissions kept as by :func:`atomic_open`.

    Raises
    ------
    DataError
        Naming the path when a target is a directory or another non-regular file (a FIFO,
        ``/dev/null``, which a set cannot replace together with the others), or its folder
        cannot be written, or writing fails (a full disk).
    """
    targets = {path: _write_target(path, regular_only=True) for path in texts}
    staged: list[tuple[str, Path]] = []
    try:
        for path, text in texts.items():
            target, st = targets[path]
            fd, tmp = _temp_beside(target)
            staged.append((tmp, target))
            try:
                with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                    fh.write(text)
                os.chmod(tmp, _mode_for(st))
            except OSError as exc:
                if exc.filename is not None:
                    raise
                raise DataError(f"cannot write {path}: {exc.strerror or exc}") from None
        with _signals_held():
            while staged:
                os.replace(*staged[0])
                staged.pop(0)
    finally:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _write_target(path: str | os.PathLike[str], *, regular_only: bool
                  ) -> tuple[Path, os.stat_result | None]:
    """The file a write to ``path`` replaces (a link followed) and its status (``None`` when
    it does not exist); a directory, and with ``regular_only`` any non-regular file, is
    refused naming ``path``."""
    target = Path(path)
    if target.is_symlink():
        target = Path(os.path.realpath(target))
    try:
        st = target.stat()
    except OSError:
        st = None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise DataError(f"cannot write {path}: is a directory")
    if regular_only and st is not None and not stat.S_ISREG(st.st_mode):
        raise DataError(f"cannot write {path}: not a regular file")
    return target, st


def _temp_beside(target: Path) -> tuple[int, str]:
    """A new hidden temporary file in the folder of ``target``: its descriptor and name."""
    directory = target.parent if str(target.parent) else Path(".")
    try:
        return tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise DataError(f"cannot write {target}: {exc.strerror or exc}") from None


def _mode_for(st: os.stat_result | None) -> int:
    """The permissions of a file replacing one of status ``st`` (a new one: ``0o666`` less
    the umask)."""
    return stat.S_IMODE(st.st_mode) if st is not None else 0o666 & ~current_umask()


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM that arrive in the block take effect when it ends (main thread only:
    other threads cannot change the handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[tuple[int, FrameType | None]] = []

    def hold(signum: int, frame: FrameType | None) -> None:
        arrived.append((signum, frame))

    previous: dict[int, Any] = {}
    for held in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(held) is not None:  # None: not set from Python, cannot be put back
            previous[held] = signal.signal(held, hold)
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        for signum, frame in arrived[:1]:
            if callable(previous[signum]):
                previous[signum](signum, frame)
            elif previous[signum] == signal.SIG_DFL:
                signal.raise_signal(signum)


def current_umask() -> int:
    """The process's umask (the permission bits new files and folders lose)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def removing_new_folders(folder: str | os.PathLike[str]) -> Iterator[None]:
    """Remove again, when the block fails, the folders of ``folder`` that do not exist yet and
    are still empty: work that makes its output folder and then fails leaves nothing behind."""
    missing = []
    probe = Path(folder).absolute()
    while not probe.exists() and probe.parent != probe:
        missing.append(probe)
        probe = probe.parent
    try:
        yield
    except BaseException:
        for made in missing:  # the deepest first
            with contextlib.suppress(OSError):
                made.rmdir()
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_open(path, "w") as fh:
        cast(IO[str], fh).write(text)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        cast(IO[bytes], fh).write(data)


def ensure_writable_dir(path: str | os.PathLike[str], *, argument: str = "path") -> Path:
    """Create directory ``path`` if needed and check that it can be written.

    Parameters
    ----------
    path : path-like
        The directory.
    argument : str
        Name of the caller's argument the directory came from, used as the message prefix
        and as :attr:`~ebs_surrogate.errors.EbsError.argument` (e.g. ``"out_dir"``).

    Raises
    ------
    DataError
        Naming ``argument`` and the directory when it cannot be created or written.
    """
    directory = _named_dir(path, argument)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"{argument} {directory}: cannot create directory ({exc.strerror})",
                        argument=argument) from None
    if not directory.is_dir():
        raise DataError(f"{argument} {directory}: not a directory", argument=argument)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=directory)
    except OSError as exc:
        raise DataError(f"{argument} {directory}: directory not writable ({exc.strerror})",
                        argument=argument) from None
    os.close(fd)
    os.unlink(tmp)
    return directory


def _named_dir(path: str | os.PathLike[str], argument: str) -> Path:
    """``Path(path)``; an empty or blank name (``Path`` would read it as ``.``) is refused."""
    if isinstance(path, str) and not path.strip():
        raise DataError(f"{argument}: empty folder name", argument=argument)
    return Path(path)


def check_writable_dir(path: str | os.PathLike[str], *, argument: str = "path") -> Path:
    """Check that directory ``path`` exists and is writable, or could be created; create nothing.

    For checking an output directory before a run that may still fail on its input, so that
    such a run leaves no empty directory behind (:func:`ensure_writable_dir` creates it later).

    Parameters
    ----------
    path : path-like
        The directory.
    argument : str
        Named in the message and as :attr:`~ebs_surrogate.errors.EbsError.argument`.

    Raises
    ------
    DataError
        If ``path`` is not a directory, or it and its nearest existing parent are not writable.
    """
    directory = _named_dir(path, argument)
    probe = directory
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        what = "not a directory" if probe == directory else f"{probe} is not a directory"
        raise DataError(f"{argument} {directory}: {what}", argument=argument)
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "directory not writable" if probe == directory else \
            f"cannot create it: {probe} is not writable"
        raise DataError(f"{argument} {directory}: {what}", argument=argument)
    return directory


def read_toml(path: Path, what: str, error: type[EbsError], argument: str | None = None
              ) -> dict[str, Any]:
    """Parse the TOML file ``path``; a read or syntax failure raises ``error`` naming ``what``.

    Parameters
    ----------
    path : Path
        An existing file (callers say "not found" in their own words).
    what : str
        How the message names the file (``"controller file x.toml"``).
    error : type of EbsError
        The error class to raise; ``argument`` is passed to it.
    """
    import tomllib  # noqa: PLC0415 - only the closed loop reads TOML

    check_document(path, what, error, argument)
    try:
        # utf-8-sig: a byte-order mark (Windows editors write one) is not part of the TOML
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what}: malformed TOML: {exc}", argument=argument) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{what}: cannot read: {exc}", argument=argument) from None
    except RecursionError:
        raise error(f"{what}: malformed TOML: nested too deeply", argument=argument) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise error(f"{what}: malformed TOML: {parse_failure(exc)}", argument=argument) from None


def toml_float(value: int | float) -> float | None:
    """A TOML (or JSON) number as a float; None for an integer beyond the floats (``1`` and 400
    zeros, which ``float`` refuses with OverflowError): callers refuse it naming the key, with
    :func:`huge_integer` saying what it was."""
    try:
        return float(value)
    except OverflowError:
        return None


def huge_integer(value: int) -> str:
    """``an integer of 401 digits, too large for a float`` (the digits themselves would fill
    the line)."""
    return f"an integer of {len(str(abs(value)))} digits, too large for a float"


def check_document(path: Path, what: str, error: type[EbsError],
                   argument: str | None = None) -> None:
    """Refuse ``path`` if it exists but is not a regular file, or is larger than
    :data:`MAX_DOCUMENT_BYTES` (``/dev/zero`` would be read without end, a FIFO would hang).

    Parameters
    ----------
    path : Path
        The file (a missing one passes: the caller says "not found" in its own words).
    what : str
        How the message names the file.
    error : type of EbsError
        The error class to raise; ``argument`` is passed to it.
    """
    try:
        st = path.stat()
    except OSError:
        return
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what}: not a regular file", argument=argument)
    if st.st_size > MAX_DOCUMENT_BYTES:
        raise error(f"{what}: {st.st_size} bytes, more than the {MAX_DOCUMENT_BYTES} a file of "
                    "this kind may have", argument=argument)


class DuplicateKey(Exception):
    """A JSON object names a key twice (JSON would silently keep the last)."""


def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` of :func:`json.loads` raising :class:`DuplicateKey`."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKey(repr(key))
        out[key] = value
    return out


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _finite_float(token: str) -> float:
    """A JSON number as a float; one beyond the doubles (1e400, which ``json`` reads as
    infinity) is refused."""
    value = float(token)
    if math.isinf(value):
        raise ValueError(f"{token} is beyond the largest double")
    return value


def read_json(path: Path, what: str, error: type[EbsError], argument: str | None = None
              ) -> Any:
    """Parse the JSON file ``path``; any read or syntax failure raises ``error`` naming ``what``.

    A UTF-8 byte order mark at the start (Windows editors write one) is skipped, as RFC 8259
    allows. Refused, besides malformed JSON: a key twice in one object, ``NaN`` and
    ``Infinity`` (not JSON), a number beyond the doubles (``1e400``, which ``json`` reads as
    infinity), nesting too deep for the parser, an integer of more digits than Python
    converts, and what :func:`check_document` refuses.

    Parameters
    ----------
    path : Path
        An existing file (callers say "not found" in their own words).
    what : str
        How the message names the file (``"baseline x.json"``).
    error : type of EbsError
        The error class to raise; ``argument`` is passed to it.
    """
    import json  # noqa: PLC0415

    check_document(path, what, error, argument)
    try:
        return json.loads(path.read_text(encoding="utf-8-sig"), object_pairs_hook=unique_keys,
                          parse_constant=_no_constant, parse_float=_finite_float)
    except json.JSONDecodeError as exc:
        raise error(f"{what}: invalid JSON at line {exc.lineno} column {exc.colno} ({exc.msg})",
                    argument=argument) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{what}: cannot read: {exc}", argument=argument) from None
    except RecursionError:
        raise error(f"{what}: invalid JSON: nested too deeply", argument=argument) from None
    except DuplicateKey as exc:
        raise error(f"{what}: invalid JSON: key {exc} appears twice in one object",
                    argument=argument) from None
    except ValueError as exc:
        raise error(f"{what}: invalid JSON: {parse_failure(exc)}", argument=argument) from None


def parse_failure(exc: ValueError) -> str:
    """What a parser's ``ValueError`` says, in a user's words (Python's limit on the digits of
    an integer names ``sys.set_int_max_str_digits``)."""
    found = re.search(r"Exceeds the limit \((\d+) digits\).*value has (\d+) digits", str(exc))
    if found:
        return f"an integer of {found[2]} digits (at most {found[1]} can be read)"
    return str(exc)
