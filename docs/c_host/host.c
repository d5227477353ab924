/* Minimal FMI 2.0 co-simulation host (reproducer of the pythonfmu 0.7.0 abort at exit).
 *
 * usage: host LIB.so GUID RESOURCE_URI STEPS [OUTPUT_VR] [unload]
 *
 * Instantiates the FMU, steps it STEPS times with time accumulated t += 1 ms (as C masters do),
 * setting value reference 0 (the first input) and reading value reference OUTPUT_VR, prints
 * it, terminates, frees the instance and returns 0 from main (optionally after dlclose).  The
 * FMUs of this project number their inputs 0 .. n-1 and their outputs from n on, so the first
 * output of a model with n inputs is OUTPUT_VR = n (the default, 1, fits one input; the FMU's
 * modelDescription.xml lists every valueReference).  With a pythonfmu FMU whose Python code
 * imports numpy the process then aborts inside exit() ("free(): corrupted unsorted chunks").
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[status %d] ", (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

#define LOAD(name)                                                 \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);            \
    if (!name) {                                                   \
        fprintf(stderr, "missing %s\n", #name);                    \
        return 3;                                                  \
    }

int main(int argc, char **argv) {
    if (argc < 5) {
        fprintf(stderr, "usage: host LIB.so GUID RESOURCE_URI STEPS [OUTPUT_VR] [unload]\n");
        return 2;
    }
    int unload = strcmp(argv[argc - 1], "unload") == 0;
    fmi2ValueReference in = 0, out = 1;
    if (argc > 5 + unload) out = (fmi2ValueReference)strtoul(argv[5], NULL, 10);
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "%s\n", dlerror());
        return 3;
    }
    LOAD(fmi2Instantiate)
    LOAD(fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode)
    LOAD(fmi2DoStep)
    LOAD(fmi2GetReal)
    LOAD(fmi2SetReal)
    LOAD(fmi2Terminate)
    LOAD(fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, argv[2], argv[3], &cb,
                                      fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 4;
    }
    fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    fmi2EnterInitializationMode(c);
    fmi2ExitInitializationMode(c);
    int steps = atoi(argv[4]);
    double t = 0.0, h = 1e-3, y = 0.0;
    for (int k = 0; k < steps; k++) {
        double u = 1.0 + (k % 100) * 0.05;
        fmi2SetReal(c, &in, 1, &u);
        fmi2Status st = fmi2DoStep(c, t, h, fmi2True);
        if (st != fmi2OK) {
            fprintf(stderr, "fmi2DoStep returned %d at step %d\n", (int)st, k);
            break;
        }
        t += h;
    }
    fmi2GetReal(c, &out, 1, &y);
    printf("output vr %u after %d steps: %.17g\n", (unsigned)out, steps, y);
    fflush(stdout);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    if (unload) dlclose(lib);
    return 0;
}
