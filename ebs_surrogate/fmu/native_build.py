"""Compile the C sources of a native FMU into binaries for linux64, win64 and darwin64.

With the ``ziglang`` package (``pip install 'ebs-surrogate[native]'``) every platform is
cross-compiled on this machine by ``python -m ziglang cc``: ``linux64`` against glibc 2.17 (so
the binary loads on any Linux of the last decade), ``win64`` (MinGW), and ``darwin64`` as a
universal binary of ``x86_64`` and ``arm64`` slices.  Without ziglang the host C compiler
(``$CC``, ``cc``, ``gcc`` or ``clang``) builds the host platform alone.

zig keeps what it compiles in its global cache (``$ZIG_GLOBAL_CACHE_DIR``, else
``$XDG_CACHE_HOME/zig`` or ``~/.cache/zig``).  The first Windows build compiles zig's MinGW C
runtime into it, which takes a minute or two; later builds take seconds.
"""

from __future__ import annotations

import os
import platform
import shutil
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path

from ..errors import FmuError

__all__ = ["PLATFORMS", "BuildResult", "build_binaries", "compile_flags", "zig_cache_dir"]

#: FMI platform folders the native runtime builds, in order.
PLATFORMS = ("linux64", "win64", "darwin64")

_EXT = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}
# zig targets per platform (several: a universal Mach-O binary of the slices).
_ZIG_TARGETS = {
    "linux64": ("x86_64-linux-gnu.2.17",),
    "win64": ("x86_64-windows-gnu",),
    "darwin64": ("x86_64-macos.10.13", "aarch64-macos.11.0"),
}
_WIN_MARKER = "ebs-surrogate-win64-runtime-built"
_TIMEOUT = 3600.0  # seconds for one compiler run (the first Windows build is the slow one)


def compile_flags() -> list[str]:
    """Compiler flags of every build (also documented in the FMU's ``sources/README.txt``)."""
    return ["-std=c99", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-ffp-contract=off",
            "-fno-fast-math"]


@dataclass(frozen=True)
class BuildResult:
    """Binaries of one build.

    Attributes
    ----------
    binaries : dict of str to bytes
        FMU path (``binaries/<platform>/<identifier><ext>``) to file content.
    compiler : str
        ``"zig <version>"`` or the host compiler's name.
    missing : tuple of str
        Platforms that could not be built (empty with ziglang), with :attr:`note` saying why.
    note : str
        One line for the user when platforms are missing, else ``""``.
    """

    binaries: dict[str, bytes]
    compiler: str
    missing: tuple[str, ...]
    note: str


def zig_cache_dir() -> Path:
    """zig's global cache directory (where the cross-compiled C runtimes are kept)."""
    env = os.environ.get("ZIG_GLOBAL_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "zig"


def build_binaries(
    src: Path,
    sources: Sequence[str],
    identifier: str,
    *,
    progress: Callable[[str], None] | None = None,
    use_zig: bool | None = None,
) -> BuildResult:
    """Compile ``sources`` (in directory ``src``) into the FMU's shared libraries.

    Parameters
    ----------
    src : Path
        Directory with the C sources and the FMI headers.
    sources : sequence of str
        The ``.c`` files to compile, relative to ``src``.
    identifier : str
        FMI ``modelIdentifier`` (the library's file name stem).
    progress : callable, optional
        Called with a short message before each compiler run.
    use_zig : bool, optional
        Force (True) or forbid (False) the zig cross-compiler; default: use it when installed.

    Returns
    -------
    BuildResult

    Raises
    ------
    FmuError
        If no compiler is available or a compilation fails (with the compiler's message).
    """
    say = progress or (lambda _msg: None)
    have_zig = find_spec("ziglang") is not None
    if use_zig is None:
        use_zig = have_zig
    if use_zig and not have_zig:
        raise FmuError("the native runtime needs the `ziglang` package to cross-compile: "
                       "pip install 'ebs-surrogate[native]'")
    src = src.resolve()
    out = src.parent / "build"
    out.mkdir(exist_ok=True)
    if use_zig:
        return _build_zig(src, list(sources), identifier, out, say)
    return _build_host(src, list(sources), identifier, out, say)


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=_TIMEOUT,
                              check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise FmuError(f"compiling {what} failed: {exc}") from None
    if proc.returncode != 0:
        raise FmuError(f"compiling {what} failed: {_first_error(proc.stderr or proc.stdout)}")


def _first_error(text: str) -> str:
    """The compiler's first error line (else its first line)."""
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error" in ln.lower()]
    return (errors or lines or ["no message"])[0]


def _build_zig(src: Path, sources: list[str], ident: str, out: Path,
               say: Callable[[str], None]) -> BuildResult:
    zig = [sys.executable, "-m", "ziglang"]
    version = subprocess.run([*zig, "version"], capture_output=True, text=True,
                             check=False).stdout.strip()
    flags = [*compile_flags(), "-I.", "-s"]
    jobs: list[tuple[str, str, Path, list[str]]] = []
    for plat in PLATFORMS:
        for target in _ZIG_TARGETS[plat]:
            lib = out / f"{target}{_EXT[plat]}"
            libs = ["-lm"] if plat != "win64" else []
            if plat == "darwin64":  # the install name, not the build path (reproducible)
                libs.append(f"-Wl,-install_name,@rpath/{ident}{_EXT[plat]}")
            cmd = [*zig, "cc", "-target", target, *flags, "-o", str(lib), *sources, *libs]
            jobs.append((plat, target, lib, cmd))
    marker = zig_cache_dir() / _WIN_MARKER
    if not marker.exists():
        say(f"the first win64 build compiles zig's MinGW C runtime (minutes, once; cached in "
            f"{zig_cache_dir()})")
    # Run the compilers side by side (each is single-threaded for files this small).
    procs = []
    for plat, target, lib, cmd in jobs:
        say(f"compiling {plat} ({target})")
        try:
            procs.append((plat, target, lib, subprocess.Popen(
                cmd, cwd=src, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
        except OSError as exc:
            raise FmuError(f"cannot run zig: {exc}") from None
    failures = _wait_all(procs)
    if failures:
        raise FmuError("compiling the native FMU failed: " + "; ".join(failures))
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        pass  # only the progress note depends on it
    binaries: dict[str, bytes] = {}
    for plat in PLATFORMS:
        slices = [(out / f"{t}{_EXT[plat]}").read_bytes() for t in _ZIG_TARGETS[plat]]
        data = slices[0] if len(slices) == 1 else universal_macho(slices)
        binaries[f"binaries/{plat}/{ident}{_EXT[plat]}"] = data
    return BuildResult(binaries, f"zig {version}", (), "")


def _wait_all(procs: list[tuple[str, str, Path, subprocess.Popen[str]]]) -> list[str]:
    """Wait for the compilers with a progress bar (elapsed time, platforms still compiling)."""
    from tqdm import tqdm

    start = time.monotonic()
    failures: list[str] = []
    pending = list(procs)
    with tqdm(total=len(procs), desc="zig cc", unit="binary", file=sys.stderr, leave=False,
              disable=None) as bar:
        while pending:
            for item in list(pending):
                plat, target, _lib, proc = item
                try:
                    _, err = proc.communicate(timeout=0.25)
                except subprocess.TimeoutExpired:
                    if time.monotonic() - start < _TIMEOUT:
                        continue
                    proc.kill()
                    _, err = proc.communicate()
                    err = f"timed out after {_TIMEOUT:.0f} s"
                if proc.returncode != 0:
                    failures.append(f"{plat} ({target}): {_first_error(err)}")
                pending.remove(item)
                bar.update()
            waiting = ", ".join(dict.fromkeys(p[0] for p in pending))
            bar.set_postfix_str(f"waiting for {waiting}" if waiting else "done")
    return failures


def _host_platform() -> str | None:
    machine = platform.machine().lower()
    if sys.platform.startswith("linux") and machine in ("x86_64", "amd64"):
        return "linux64"
    if sys.platform == "darwin":
        return "darwin64"
    if sys.platform == "win32" and machine in ("amd64", "x86_64"):
        return "win64"
    return None


def _build_host(src: Path, sources: list[str], ident: str, out: Path,
                say: Callable[[str], None]) -> BuildResult:
    plat = _host_platform()
    env_cc = os.environ.get("CC")
    cc = next((c for c in ([env_cc] if env_cc else []) + ["cc", "gcc", "clang"]
               if c and shutil.which(c)), None)
    if plat is None or cc is None:
        raise FmuError(
            "cannot build the native FMU: the `ziglang` package is not installed "
            "(pip install 'ebs-surrogate[native]') and "
            + ("no host C compiler (cc, gcc, clang or $CC) was found" if cc is None
               else f"this host ({sys.platform}/{platform.machine()}) is not an FMI platform"))
    lib = out / f"{ident}{_EXT[plat]}"
    say(f"compiling {plat} with the host compiler {cc}")
    _run([cc, *compile_flags(), "-Wno-unknown-pragmas", "-I.", "-o", str(lib),
          *sources, "-lm"], src, plat)
    missing = tuple(p for p in PLATFORMS if p != plat)
    note = (f"the `ziglang` package is not installed (pip install 'ebs-surrogate[native]'): "
            f"built {plat} only, with the host compiler {cc}; missing {', '.join(missing)}")
    return BuildResult({f"binaries/{plat}/{ident}{_EXT[plat]}": lib.read_bytes()}, cc,
                       missing, note)


# Mach-O CPU types of the slices zig builds (mach/machine.h).
_CPU_TYPES = {0x01000007: 12, 0x0100000C: 14}  # x86_64: align 2^12, arm64: align 2^14


def universal_macho(slices: Sequence[bytes]) -> bytes:
    """Join thin 64-bit Mach-O files into one universal ("fat") binary, as ``lipo -create``.

    The fat header (``FAT_MAGIC``, big-endian) lists each slice's CPU type, subtype, offset,
    size and alignment; each slice starts at a multiple of its alignment.
    """
    archs = []
    for data in slices:
        magic, cputype, subtype = struct.unpack_from("<IiI", data)
        if magic != 0xFEEDFACF or cputype not in _CPU_TYPES:
            raise FmuError("zig did not produce a 64-bit Mach-O slice for darwin64")
        archs.append((cputype, subtype, data, _CPU_TYPES[cputype]))
    header = struct.pack(">II", 0xCAFEBABE, len(archs))
    offset = len(header) + 20 * len(archs)
    entries, body = [], b""
    for cputype, subtype, data, align in archs:
        pos = -(-(offset + len(body)) // (1 << align)) * (1 << align)
        body += b"\0" * (pos - offset - len(body)) + data
        entries.append(struct.pack(">iIIII", cputype, subtype, pos, len(data), align))
    return header + b"".join(entries) + body
