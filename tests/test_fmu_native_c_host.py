"""The native runtime seen from a C host (dlopen, a printf-style logger), as an FMI importer
that is not fmpy calls it: arguments fmpy never passes (NULL pointers, buffers larger than
asked for).  The library is built from the FMU's `sources/` with the host C compiler."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from tests.models import actuator_model
from tests.test_fmu_hosts import CC, _cc, _sources, needs_cc

GUID = "{00000000-0000-0000-0000-000000000000}"

#: A host that runs one check (argv[2]) on the library argv[1] and prints `name status` lines
#: and, last, `log errors=<n> bad=<n>` (messages of status fmi2Error; messages that were not a
#: valid printf format without arguments, or came with another componentEnvironment).
HOST = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

static int env_token, n_errors, n_bad;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    const char *m;
    (void)name;
    (void)category;
    if (env != &env_token) n_bad++;
    for (m = message; *m; m++)
        if (*m == '%' && *++m != '%') n_bad++;
    if (status == fmi2Error) n_errors++;
}

#define LOAD(T, n) T *n = (T *)dlsym(lib, #n)

int main(int argc, char **argv)
{
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    const char *check = argv[2];
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, &env_token};
    fmi2Component c;
    if (lib == NULL) return 3;
    LOAD(fmi2InstantiateTYPE, fmi2Instantiate);
    LOAD(fmi2SetupExperimentTYPE, fmi2SetupExperiment);
    LOAD(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode);
    LOAD(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode);
    LOAD(fmi2DoStepTYPE, fmi2DoStep);
    LOAD(fmi2FreeInstanceTYPE, fmi2FreeInstance);
    LOAD(fmi2GetStatusTYPE, fmi2GetStatus);
    LOAD(fmi2GetRealStatusTYPE, fmi2GetRealStatus);
    LOAD(fmi2GetIntegerStatusTYPE, fmi2GetIntegerStatus);
    LOAD(fmi2GetBooleanStatusTYPE, fmi2GetBooleanStatus);
    LOAD(fmi2GetStringStatusTYPE, fmi2GetStringStatus);
    LOAD(fmi2GetFMUstateTYPE, fmi2GetFMUstate);
    LOAD(fmi2SetFMUstateTYPE, fmi2SetFMUstate);
    LOAD(fmi2FreeFMUstateTYPE, fmi2FreeFMUstate);
    LOAD(fmi2SerializedFMUstateSizeTYPE, fmi2SerializedFMUstateSize);
    LOAD(fmi2SerializeFMUstateTYPE, fmi2SerializeFMUstate);
    LOAD(fmi2DeSerializeFMUstateTYPE, fmi2DeSerializeFMUstate);
    c = fmi2Instantiate("host", fmi2CoSimulation, argv[3], "file:///nowhere/resources", &cb,
                        fmi2False, fmi2False);
    if (c == NULL) return 4;
    fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    fmi2EnterInitializationMode(c);
    fmi2ExitInitializationMode(c);
    fmi2DoStep(c, 0.0, 1e-3, fmi2True);
    if (strcmp(check, "status_null") == 0) {
        printf("GetStatus %d\n", (int)fmi2GetStatus(c, fmi2DoStepStatus, NULL));
        printf("GetRealStatus %d\n", (int)fmi2GetRealStatus(c, fmi2LastSuccessfulTime, NULL));
        printf("GetIntegerStatus %d\n", (int)fmi2GetIntegerStatus(c, fmi2DoStepStatus, NULL));
        printf("GetBooleanStatus %d\n", (int)fmi2GetBooleanStatus(c, fmi2Terminated, NULL));
        printf("GetStringStatus %d\n", (int)fmi2GetStringStatus(c, fmi2PendingStatus, NULL));
    }
    if (strcmp(check, "serialize_larger") == 0) {
        fmi2FMUstate st = NULL, back = NULL;
        size_t size = 0;
        char *buf;
        fmi2GetFMUstate(c, &st);
        fmi2SerializedFMUstateSize(c, st, &size);
        buf = (char *)calloc(size + 64, 1);
        printf("larger %d\n", (int)fmi2SerializeFMUstate(c, st, buf, size + 64));
        printf("deserialize %d\n", (int)fmi2DeSerializeFMUstate(c, buf, size, &back));
        printf("set %d\n", (int)(back ? fmi2SetFMUstate(c, back) : 99));
        printf("smaller %d\n", (int)fmi2SerializeFMUstate(c, st, buf, size - 1));
        fmi2FreeFMUstate(c, &back);
        fmi2FreeFMUstate(c, &st);
        free(buf);
    }
    fmi2FreeInstance(c);
    printf("log errors=%d bad=%d\n", n_errors, n_bad);
    return 0;
}
"""


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the C host, the actuator model's library built from its sources)."""
    if CC is None:
        pytest.skip("no host C compiler (cc, gcc or clang)")
    root = tmp_path_factory.mktemp("c_host")
    src, files = _sources(root, actuator_model(), "act")
    lib = root / "act.so"
    r = _cc("-std=c99", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-ffp-contract=off",
            "-o", lib, *files, "-lm", cwd=src)
    assert r.returncode == 0, r.stderr
    (root / "host.c").write_text(HOST)
    exe = root / "host"
    r = _cc("-std=c99", f"-I{src}", "-o", exe, root / "host.c", "-ldl", cwd=root)
    assert r.returncode == 0, r.stderr
    return exe, lib


def _run(host: tuple[Path, Path], check: str) -> dict[str, str]:
    exe, lib = host
    r = subprocess.run([str(exe), str(lib), check, GUID], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 0, (r.returncode, r.stdout, r.stderr)
    return dict(line.split(" ", 1) for line in r.stdout.splitlines())


@needs_cc
def test_a_null_status_pointer_is_an_error(host: tuple[Path, Path]) -> None:
    # A NULL value pointer was answered fmi2Discard ("the information is not available", and a
    # message saying that doStep never returns fmi2Pending) by every status inquiry; it is an
    # invalid argument: fmi2Error, logged as such, nothing written.
    out = _run(host, "status_null")
    for call in ("GetStatus", "GetRealStatus", "GetIntegerStatus", "GetBooleanStatus",
                 "GetStringStatus"):
        assert out[call] == "3", (call, out)
    assert out["log"] == "errors=5 bad=0", out


@needs_cc
def test_a_state_serializes_into_a_larger_buffer(host: tuple[Path, Path]) -> None:
    # `size` is the length of the host's buffer (FMI 2.0.5, 2.1.8); one larger than
    # fmi2SerializedFMUstateSize (a host reusing a buffer) was refused with fmi2Error.  The
    # state takes its first bytes and deserializes from them; a smaller buffer is still refused.
    out = _run(host, "serialize_larger")
    assert (out["larger"], out["deserialize"], out["set"], out["smaller"]) == ("0", "0", "0", "3")
    assert out["log"] == "errors=1 bad=0", out
