/*
 * fuzz_worker_common.h -- what the C fuzz workers of both FMI versions share (fuzz_worker.c,
 * FMI 2.0; fuzz3_worker.c, FMI 3.0): the library, reading a request, writing a reply, and the
 * commands on state slots and byte buffers (fuzz_worker.py's protocol).  The FMU-state
 * functions of FMI 2.0 and 3.0 have the same C signatures (an int status, a void * state,
 * size_t sizes, a byte buffer), so one implementation serves both, by the version's names.
 */
#ifndef FUZZ_WORKER_COMMON_H
#define FUZZ_WORKER_COMMON_H

#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_INSTANCES 4
#define MAX_SLOTS 4

typedef int Status;
typedef void *State;

static const char *program; /* for messages: the worker's name */
static void *lib;
static State slot[MAX_SLOTS];
static unsigned char *buf[MAX_SLOTS];
static size_t buf_size[MAX_SLOTS];
static char logged[4096]; /* what the FMU logged during the current call, comma-separated */

/* `name UNZIPDIR MODELIDENTIFIER TOKEN`: the FMU's library UNZIPDIR/binaries/PLATFORM/ID.so
 * loaded; exits 2 on a wrong command line or a library that cannot be loaded */
static void start_worker(int argc, char **argv, const char *name, const char *platform,
                         const char *token_name)
{
    program = name;
    if (argc != 4) {
        fprintf(stderr, "usage: %s UNZIPDIR MODELIDENTIFIER %s\n", name, token_name);
        exit(2);
    }
    const char *unzipdir = argv[1], *id = argv[2];
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", unzipdir, platform, id);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "%s: dlopen(%s): %s\n", program, path, dlerror());
        exit(2);
    }
}

static void *fn(const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "%s: %s is missing\n", program, name);
        exit(2);
    }
    return f;
}

/* the next token of the request: as text, or as a number (strtod reads nan, inf) */
static char *word(void) { return strtok(NULL, " \n"); }
static double num(void) { char *t = word(); return t ? strtod(t, NULL) : 0.0; }
static long whole(void) { return (long)num(); }

static void reply(Status status, const char *values)
{
    printf("%d %s%s%s\n", status, logged[0] ? logged : "-", values[0] ? " " : "", values);
    fflush(stdout);
}

/* The next request into `line`: its command (NULL at the end of input or at "quit") and its
 * instance *i, a bad one answered here; what the last call logged and read is cleared. */
static char *next_request(char *line, int size, char *values, long *i)
{
    while (fgets(line, size, stdin)) {
        logged[0] = values[0] = 0;
        char *cmd = strtok(line, " \n");
        if (!cmd || !strcmp(cmd, "quit"))
            return NULL;
        *i = whole();
        if (*i >= 0 && *i < MAX_INSTANCES)
            return cmd;
        reply(-1, "bad-instance");
    }
    return NULL;
}

/* one more value, space-separated, at the end of `values` */
static void append(char *values, size_t size, const char *fmt, ...)
{
    size_t len = strlen(values);
    if (len)
        values[len++] = ' ', values[len] = 0;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(values + len, size - len, fmt, ap);
    va_end(ap);
}

/* a version's names of the FMU-state functions */
typedef struct {
    const char *get, *set, *free, *size, *serialize, *deserialize;
} StateCalls;

/* gets|sets|frees I S, ser I S B, cut I B, deser I B S, forget I S, clear I on instance c;
 * -1: a bad slot, buffer or command */
static Status state_call(void *c, const char *cmd, char *values, size_t size,
                         const StateCalls *calls)
{
    if (!strcmp(cmd, "clear")) {
        for (int j = 0; j < MAX_SLOTS; j++) {
            slot[j] = NULL;
            free(buf[j]);
            buf[j] = NULL;
            buf_size[j] = 0;
        }
        return 0;
    }
    long s = whole(); /* a state slot; cut and deser: a buffer */
    if (s < 0 || s >= MAX_SLOTS)
        return -1;
    if (!strcmp(cmd, "gets") || !strcmp(cmd, "frees")) {
        Status (*f)(void *, State *) = fn(cmd[0] == 'g' ? calls->get : calls->free);
        return f(c, &slot[s]);
    }
    if (!strcmp(cmd, "sets")) {
        Status (*f)(void *, State) = fn(calls->set);
        return f(c, slot[s]);
    }
    if (!strcmp(cmd, "forget")) { /* its state died with its instance */
        slot[s] = NULL;
        return 0;
    }
    if (!strcmp(cmd, "cut")) { /* buffer s to half: a corrupt state */
        buf_size[s] /= 2;
        return 0;
    }
    long other = whole();
    if (other < 0 || other >= MAX_SLOTS)
        return -1;
    if (!strcmp(cmd, "ser")) { /* slot s into buffer `other` */
        Status (*size_of)(void *, State, size_t *) = fn(calls->size);
        Status (*f)(void *, State, unsigned char *, size_t) = fn(calls->serialize);
        size_t n = 0;
        Status st = size_of(c, slot[s], &n);
        if (st <= 1) {
            unsigned char *data = malloc(n ? n : 1);
            st = f(c, slot[s], data, n);
            if (st <= 1) { free(buf[other]); buf[other] = data; buf_size[other] = n; }
            else free(data);
        }
        append(values, size, "%zu", n);
        return st;
    }
    if (!strcmp(cmd, "deser")) { /* buffer s into slot `other` */
        if (!buf[s])
            return -1;
        Status (*f)(void *, const unsigned char *, size_t, State *) = fn(calls->deserialize);
        return f(c, buf[s], buf_size[s], &slot[other]);
    }
    return -1;
}

#endif
