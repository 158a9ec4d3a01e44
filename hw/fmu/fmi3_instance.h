/* The FMI 3.0 instance shared by fmi3_wrapper.c and fmi3_unused.c: its state
 * machine, its logging helpers and the CHECK prologue of every function. */
#ifndef HELI_FMI3_INSTANCE_H
#define HELI_FMI3_INSTANCE_H

#include "fmi3Functions.h"
#include "heli_core.h"

#if defined(__GNUC__)
#pragma GCC visibility push(hidden)
#endif

enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT = 1 << 1,
    ST_EVENT = 1 << 2,
    ST_CONT = 1 << 3,
    ST_STEP = 1 << 4,
    ST_TERMINATED = 1 << 5,
};
#define ST_RUNNING (ST_EVENT | ST_CONT | ST_STEP)
#define ST_ANY (ST_INSTANTIATED | ST_INIT | ST_RUNNING | ST_TERMINATED)

#define IS_ME 0
#define IS_CS 1

typedef struct {
    HeliModel m;
    fmi3LogMessageCallback log;
    fmi3InstanceEnvironment env;
    char *name;
    int type;
    int state;
    int logging;
} Inst;

/* log through the host's logMessage (fmi3OK messages only with debug logging on) */
void heli3_log(Inst *c, fmi3Status status, const char *category, const char *fmt, ...);
/* log "fn: why" as an error and return fmi3Error */
fmi3Status heli3_fail(Inst *c, const char *fn, const char *why);
/* 0 when the instance is in one of the allowed states, else log and 1 */
int heli3_bad_state(Inst *c, const char *fn, int allowed);
/* 0 when the instance has the interface type, else log and 1 */
int heli3_bad_type(Inst *c, const char *fn, int type);

#if defined(__GNUC__)
#pragma GCC visibility pop
#endif

#define CHECK(fn, allowed)                                                                     \
    Inst *c = (Inst *)instance;                                                                \
    if (!c) return fmi3Error;                                                                  \
    if (heli3_bad_state(c, fn, allowed)) return fmi3Error;                                     \
    heli3_log(c, fmi3OK, "logCalls", "%s", fn)

#define CHECK_PTR(fn, p, n)                                                                    \
    if ((n) > 0 && !(p)) return heli3_fail(c, fn, "null array argument")

#endif
