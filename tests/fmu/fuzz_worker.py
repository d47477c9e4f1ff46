"""The Python side of the FMI fuzzer (tests/fmu/test_fmu_fuzz.py): a child process that runs
FMI 2.0 calls on one FMU through fmpy's FMU2Slave, as told on stdin, so that a crash of the FMU
is the death of this process, not of the test run.  fuzz_worker.c speaks the same protocol from
a host with no Python in it.

    python fuzz_worker.py UNZIPDIR MODELIDENTIFIER GUID

One request a line: ``COMMAND INSTANCE ARGS...`` (numbers as Python or C print them, nan and
inf included); one reply a line: ``STATUS LOGGED [VALUES...]``, where STATUS is what the FMI
function returned (-1: the request itself was bad), LOGGED the statuses of the messages the FMU
logged during the call, comma-separated ("-": none), VALUES what a getter read.

    new I LOGGING_ON            fmi2Instantiate (status 0: an instance, 3: NULL)
    free I | enter I | exit I | term I | reset I | debug I ON
    setup I TOL_DEFINED TOL START STOP_DEFINED STOP
    setr I N VR.. V.. | seti I N VR.. V.. | getr I N VR.. | geti I N VR..
    step I T H                  fmi2DoStep(T, H, noSetFMUStatePriorToCurrentPoint = false)
    gets I S | sets I S | frees I S     fmi2Get/Set/FreeFMUstate on state slot S (4 slots,
                                        shared by the instances; a freed slot holds NULL)
    ser I S B                   fmi2SerializeFMUstate of slot S into buffer B (replies the size)
    cut I B                     truncate buffer B to half (a corrupt serialised state)
    deser I B S                 fmi2DeSerializeFMUstate of buffer B into slot S
    clear I                     forget every slot and buffer (a new sequence; no FMI call)
    forget I S                  set slot S to NULL (its state died with its instance)
    dump I B | load I B HEX     buffer B as hex, and back (to carry a state to another
                                worker; this worker only)
    quit
"""
import sys
from ctypes import byref, c_char, c_double, c_int, c_size_t, c_uint, c_void_p

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
from fmpy.logging import addLoggerProxy

SLOTS = 4
LOGGED = []


def _log(env, name, status, category, message):
    LOGGED.append(int(status))


def fmpy_caller(fmu):
    """raw(name, *args): the FMI function ``name`` of fmpy's ``fmu`` called, its status an int
    (fmpy raises on a status > Warning)."""
    def raw(name, *args):
        try:
            return int(getattr(fmu, name)(*args) or 0)
        except FMICallException as exc:
            return int(exc.status)
    return raw


#: the commands on state slots and byte buffers (state_command), the same for both versions
STATE_COMMANDS = ("gets", "sets", "frees", "ser", "clear", "forget", "dump", "load", "cut",
                  "deser")
#: FMI 2.0's names of the FMU-state calls (fuzz3_worker.py passes FMI 3.0's)
STATE_CALLS2 = {"get": "fmi2GetFMUstate", "set": "fmi2SetFMUstate", "free": "fmi2FreeFMUstate",
                "size": "fmi2SerializedFMUstateSize", "serialize": "fmi2SerializeFMUstate",
                "deserialize": "fmi2DeSerializeFMUstate"}


def state_command(cmd, args, c, raw, calls, byte, slots, buffers):
    """(status, values) of a STATE_COMMANDS command on instance ``c``: ``raw(name, ...)`` calls
    the FMU, ``calls`` names its FMU-state functions, ``byte`` is its byte type (fmi2Byte,
    fmi3Byte); ``slots`` (a list, changed in place) and ``buffers`` (a dict) are the worker's."""
    values = []
    if cmd in ("gets", "sets", "frees"):
        s = int(args[0])
        if cmd == "sets":
            return raw(calls["set"], c, slots[s]), values
        return raw(calls["get"] if cmd == "gets" else calls["free"], c, byref(slots[s])), values
    if cmd == "ser":
        s, b = int(args[0]), int(args[1])
        size = c_size_t()
        status = raw(calls["size"], c, slots[s], byref(size))
        if status <= 1:
            data = (byte * max(size.value, 1))()
            status = raw(calls["serialize"], c, slots[s], data, size.value)
            if status <= 1:
                buffers[b] = bytes(data[:size.value])
        return status, [str(size.value)]
    if cmd == "clear":
        slots[:] = [c_void_p() for _ in slots]
        buffers.clear()
    elif cmd == "forget":
        slots[int(args[0])] = c_void_p()
    elif cmd == "dump":
        values = [buffers[int(args[0])].hex()]
    elif cmd == "load":
        buffers[int(args[0])] = bytes.fromhex(args[1])
    elif cmd == "cut":
        b = int(args[0])
        buffers[b] = buffers[b][:len(buffers[b]) // 2]
    elif cmd == "deser":
        b, s = int(args[0]), int(args[1])
        data = buffers[b]
        buf = (byte * max(len(data), 1)).from_buffer_copy(data or b"\0")
        return raw(calls["deserialize"], c, buf, len(data), byref(slots[s])), values
    return 0, values

def serve(handle, logged, instances, raw, calls, byte):
    """Answer the requests on stdin until ``quit``: the STATE_COMMANDS here (state_command on
    this worker's slots and buffers, ``calls`` and ``byte`` its version's), every other one by
    ``handle(cmd, instance, args)``, which makes the call and returns (status, values);
    ``instances`` maps an instance number to the FMU's, ``logged`` is the list the FMU's
    logger appends to."""
    slots = [c_void_p() for _ in range(SLOTS)]
    buffers = {}
    for line in sys.stdin:
        words = line.split()
        if not words or words[0] == "quit":
            break
        logged.clear()
        cmd, i, args = words[0], int(words[1]), words[2:]
        if cmd in STATE_COMMANDS:
            status, values = state_command(cmd, args, instances.get(i), raw, calls, byte, slots,
                                           buffers)
        else:
            status, values = handle(cmd, i, args)
        sys.stdout.write(" ".join([str(status), ",".join(str(x) for x in logged) or "-",
                                   *values]) + "\n")
        sys.stdout.flush()


def main(unzipdir, model_identifier, guid):
    logger = fmi2CallbackLoggerTYPE(_log)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = logger
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(callbacks))
    # one FMU2Slave loads the library; each instance is a component of it
    fmu = FMU2Slave(guid=guid, unzipDirectory=unzipdir, modelIdentifier=model_identifier,
                    instanceName="fuzz")
    from pathlib import Path
    uri = Path(unzipdir, "resources").as_uri().encode()
    components = {}
    raw = fmpy_caller(fmu)

    def handle(cmd, i, args):
        c = components.get(i)
        values = []
        if cmd == "new":
            c = fmu.fmi2Instantiate(f"fuzz{i}".encode(), 1, guid.encode(), uri, byref(callbacks),
                                    0, int(args[0]))
            components[i] = c
            status = 0 if c else 3
        elif cmd == "free":
            fmu.fmi2FreeInstance(c)
            components.pop(i, None)
            status = 0
        elif cmd == "debug":
            status = raw("fmi2SetDebugLogging", c, int(args[0]), 0, None)
        elif cmd == "setup":
            status = raw("fmi2SetupExperiment", c, int(args[0]), float(args[1]), float(args[2]),
                         int(args[3]), float(args[4]))
        elif cmd in ("enter", "exit", "term", "reset"):
            status = raw({"enter": "fmi2EnterInitializationMode", "exit": "fmi2ExitInitializationMode",
                          "term": "fmi2Terminate", "reset": "fmi2Reset"}[cmd], c)
        elif cmd in ("setr", "getr", "seti", "geti"):
            n = int(args[0])
            vr = (c_uint * n)(*(int(a) for a in args[1:1 + n]))
            kind = c_double if cmd[3] == "r" else c_int
            conv = float if cmd[3] == "r" else lambda s: int(float(s))
            v = (kind * n)(*(conv(a) for a in args[1 + n:1 + 2 * n])) if cmd[0] == "s" else (kind * n)()
            name = {"setr": "fmi2SetReal", "getr": "fmi2GetReal", "seti": "fmi2SetInteger",
                    "geti": "fmi2GetInteger"}[cmd]
            status = raw(name, c, vr, n, v)
            if cmd[0] == "g" and status <= 1:
                values = [repr(float(x)) if cmd[3] == "r" else str(int(x)) for x in v]
        elif cmd == "step":
            status = raw("fmi2DoStep", c, float(args[0]), float(args[1]), 0)
        else:
            status = -1
        return status, values

    serve(handle, LOGGED, components, raw, STATE_CALLS2, c_char)


if __name__ == "__main__":
    main(*sys.argv[1:4])
