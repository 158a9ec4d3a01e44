/* A minimal FMI 2 importer without libm: dlopen(RTLD_NOW) the binary, run it 1 s in
 * Co-Simulation at 10 ms steps with Vf = 3 V, Vb = 4 V, print the states.
 * Usage: loader <heli.so> <guid>. Exit 1 on any failure (message on stdout). */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)category;
    if (status != fmi2OK) printf("log: %s\n", message);
}

#define SYM(T, name)                                                                      \
    T name = (T)dlsym(h, #name);                                                          \
    if (!name) {                                                                          \
        printf("missing %s\n", #name);                                                    \
        return 1;                                                                         \
    }

int main(int argc, char **argv) {
    if (argc != 3) return 1;
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        printf("dlopen failed: %s\n", dlerror());
        return 1;
    }
    SYM(fmi2InstantiateTYPE *, fmi2Instantiate)
    SYM(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    SYM(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    SYM(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    SYM(fmi2SetRealTYPE *, fmi2SetReal)
    SYM(fmi2GetRealTYPE *, fmi2GetReal)
    SYM(fmi2DoStepTYPE *, fmi2DoStep)
    SYM(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("loader", fmi2CoSimulation, argv[2], "", &cb, 0, 0);
    if (!c) {
        printf("fmi2Instantiate failed\n");
        return 1;
    }
    const fmi2ValueReference vu[2] = {10, 11}; /* hw.fmu.layout.VR_U */
    const fmi2Real u[2] = {3.0, 4.0};
    if (fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) || fmi2EnterInitializationMode(c) ||
        fmi2ExitInitializationMode(c) || fmi2SetReal(c, vu, 2, u))
        return 1;
    for (int k = 0; k < 100; k++) {
        if (fmi2DoStep(c, 0.01 * k, 0.01, 1) != fmi2OK) return 1;
    }
    fmi2ValueReference vx[6];
    fmi2Real x[6];
    for (int i = 0; i < 6; i++) vx[i] = 200 + i; /* hw.fmu.layout.VR_X */
    if (fmi2GetReal(c, vx, 6, x)) return 1;
    for (int i = 0; i < 6; i++) printf("%.17g\n", x[i]);
    fmi2FreeInstance(c);
    return 0;
}
