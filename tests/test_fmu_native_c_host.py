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

static int env_token, n_errors, n_bad, n_alloc;

static void *counting_calloc(size_t n, size_t size)
{
    n_alloc++;
    return calloc(n, size);
}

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
    if (strcmp(check, "instantiate") == 0) {
        /* FMI 2.0.5, 2.1.5: file:/ and file:/// (with or without authority) must be understood;
         * this FMU reads nothing from resources/, so any location (or none) runs */
        static const char *const where[] = {"file:///tmp/a%20b/resources", "file:/tmp/x/resources",
                                            "file://localhost/tmp/x/resources/", NULL};
        fmi2CallbackFunctions quiet = {NULL, counting_calloc, free, NULL, NULL};
        fmi2ValueReference bad = 0xFFFFFFFFu, in = 0;
        double v = 0.0, u;
        int i;
        LOAD(fmi2GetRealTYPE, fmi2GetReal);
        LOAD(fmi2SetRealTYPE, fmi2SetReal);
        cb.allocateMemory = counting_calloc;
        for (i = 0; i < 4; i++) {
            c = fmi2Instantiate("host", fmi2CoSimulation, argv[3], where[i], &cb, fmi2False,
                                fmi2False);
            if (c == NULL) return 5;
            fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
            fmi2EnterInitializationMode(c);
            fmi2ExitInitializationMode(c);
            printf("where%d %d\n", i, (int)fmi2DoStep(c, 0.0, 1e-3, fmi2True));
            fmi2FreeInstance(c);
        }
        /* no logger: errors, an excursion warning and a discarded step are not logged */
        c = fmi2Instantiate("host", fmi2CoSimulation, argv[3], NULL, &quiet, fmi2False, fmi2True);
        if (c == NULL) return 6;
        printf("nolog_get %d\n", (int)fmi2GetReal(c, &bad, 1, &v));
        fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        fmi2EnterInitializationMode(c);
        fmi2ExitInitializationMode(c);
        u = 1e6;
        fmi2SetReal(c, &in, 1, &u);
        printf("nolog_far %d\n", (int)fmi2DoStep(c, 0.0, 1e-3, fmi2True));
        u = 0.0 / 0.0;
        fmi2SetReal(c, &in, 1, &u);
        printf("nolog_nan %d\n", (int)fmi2DoStep(c, 1e-3, 1e-3, fmi2True));
        fmi2FreeInstance(c);
        printf("guid %d\n", fmi2Instantiate("host", fmi2CoSimulation, "{other}", NULL, &cb, 0, 0)
                            == NULL);
        printf("me %d\n", fmi2Instantiate("host", fmi2ModelExchange, argv[3], NULL, &cb, 0, 0)
                          == NULL);
        fmi2FreeInstance(NULL);
        printf("alloc %d\n", n_alloc); /* canNotUseMemoryManagementFunctions="true" */
    }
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
        printf("free_null %d\n", (int)fmi2FreeFMUstate(c, NULL));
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
    assert out["free_null"] == "0", out  # fmi2FreeFMUstate(c, NULL): nothing to free
    assert out["log"] == "errors=1 bad=0", out


@needs_cc
def test_instantiation_as_a_c_host_may_call_it(host: tuple[Path, Path]) -> None:
    # What the README promises a C host: every resource-location form FMI 2.0 allows, and none;
    # a NULL logger (no message, no crash); a wrong GUID or fmuType refused (logged, NULL); no
    # use of allocateMemory (canNotUseMemoryManagementFunctions); fmi2FreeInstance(NULL).
    out = _run(host, "instantiate")
    assert [out[f"where{i}"] for i in range(4)] == ["0"] * 4, out
    assert (out["nolog_get"], out["nolog_far"], out["nolog_nan"]) == ("3", "0", "2"), out
    assert (out["guid"], out["me"], out["alloc"]) == ("1", "1", "0"), out
    assert out["log"] == "errors=2 bad=0", out
