"""The Python side of the FMI 3.0 fuzzer (tests/fmu/test_fmu3_fuzz.py): a child process that
runs FMI 3.0 calls on one FMU through fmpy's FMU3Slave, as told on stdin, so that a crash of
the FMU is the death of this process, not of the test run (fuzz_host.Worker drives it).

    python fuzz3_worker.py UNZIPDIR MODELIDENTIFIER INSTANTIATIONTOKEN

One request a line: ``COMMAND INSTANCE ARGS...``; one reply a line: ``STATUS LOGGED
[VALUES...]`` as fuzz_worker.py's, except that each logged message is written as
``10 * status + category`` (category: its index in the modelDescription's <LogCategories>,
9 for NULL or one not declared there), so that fuzz_host's parser still reads integers.

    new I LOGGING_ON EVENT_MODE     fmi3InstantiateCoSimulation (0: an instance, 3: NULL)
    free I | exit I | term I | reset I | cfg I | xcfg I
                                    (cfg: fmi3EnterConfigurationMode, xcfg: fmi3Exit...)
    debug I ON NCAT CAT..           fmi3SetDebugLogging (NCAT 0: categories = NULL)
    enter I TOL_DEFINED TOL START STOP_DEFINED STOP     fmi3EnterInitializationMode
    setf|seti|setu I NVR VR.. NV V..    fmi3SetFloat64 / Int32 / UInt64 with nValues = NV
    getf|geti|getu I NVR VR.. NV        fmi3GetFloat64 / Int32 / UInt64; replies the NV
                                        values, and the word ``overrun`` where the FMU wrote
                                        past them (the buffer has 64 guard elements)
    step I T H                      fmi3DoStep(T, H, noSetFMUStatePriorToCurrentPoint =
                                    false); replies eventHandlingNeeded terminateSimulation
                                    earlyReturn lastSuccessfulTime
    gets I S | sets I S | frees I S | ser I S B | cut I B | deser I B S | clear I
    forget I S | dump I B | load I B HEX        as fuzz_worker.py (FMI 3.0's functions)
    quit
"""
import sys
import xml.etree.ElementTree as ET
from ctypes import byref, c_bool, c_char_p, c_double, c_int32, c_uint8, c_uint32, c_uint64
from pathlib import Path

from fmpy.fmi3 import FMU3Slave, fmi3IntermediateUpdateCallback, fmi3LogMessageCallback

from fuzz_worker import fmpy_caller, serve  # beside this file (its folder: sys.path[0])

#: FMI 3.0's names of the FMU-state calls (fuzz_worker.state_command)
STATE_CALLS3 = {"get": "fmi3GetFMUState", "set": "fmi3SetFMUState", "free": "fmi3FreeFMUState",
                "size": "fmi3SerializedFMUStateSize", "serialize": "fmi3SerializeFMUState",
                "deserialize": "fmi3DeserializeFMUState"}

GUARD = 64
LOGGED = []
CATEGORIES = []


def _log(env, status, category, message):
    name = category.decode(errors="replace") if category else None
    cat = CATEGORIES.index(name) if name in CATEGORIES else 9
    LOGGED.append(10 * int(status) + cat)


def main(unzipdir, model_identifier, token):
    md = ET.parse(Path(unzipdir, "modelDescription.xml")).getroot()
    CATEGORIES.extend(c.get("name") for c in md.iter("Category"))
    logger = fmi3LogMessageCallback(_log)
    no_update = fmi3IntermediateUpdateCallback()
    fmu = FMU3Slave(guid=token, unzipDirectory=unzipdir, modelIdentifier=model_identifier,
                    instanceName="fuzz")
    resources = (str(Path(unzipdir, "resources")) + "/").encode()
    instances = {}
    kinds = {"f": (c_double, float, repr), "i": (c_int32, lambda s: int(float(s)), str),
             "u": (c_uint64, lambda s: int(float(s)) % 2**64, str)}
    names = {"setf": "fmi3SetFloat64", "seti": "fmi3SetInt32", "setu": "fmi3SetUInt64",
             "getf": "fmi3GetFloat64", "geti": "fmi3GetInt32", "getu": "fmi3GetUInt64"}

    raw = fmpy_caller(fmu)

    def handle(cmd, i, args):
        c = instances.get(i)
        values = []
        if cmd == "new":
            c = fmu.fmi3InstantiateCoSimulation(
                f"fuzz{i}".encode(), token.encode(), resources, False, bool(int(args[0])),
                bool(int(args[1])), False, None, 0, None, logger, no_update)
            if c:
                instances[i] = c
            status = 0 if c else 3
        elif cmd == "free":
            fmu.fmi3FreeInstance(c)
            instances.pop(i, None)
            status = 0
        elif cmd == "debug":
            n = int(args[1])
            cats = (c_char_p * n)(*(a.encode() for a in args[2:2 + n])) if n else None
            status = raw("fmi3SetDebugLogging", c, bool(int(args[0])), n, cats)
        elif cmd == "enter":
            status = raw("fmi3EnterInitializationMode", c, bool(int(args[0])), float(args[1]),
                         float(args[2]), bool(int(args[3])), float(args[4]))
        elif cmd in ("exit", "term", "reset", "cfg", "xcfg"):
            status = raw({"exit": "fmi3ExitInitializationMode", "term": "fmi3Terminate",
                          "reset": "fmi3Reset", "cfg": "fmi3EnterConfigurationMode",
                          "xcfg": "fmi3ExitConfigurationMode"}[cmd], c)
        elif cmd in names:
            ctype, conv, text = kinds[cmd[3]]
            nvr = int(args[0])
            vr = (c_uint32 * max(nvr, 1))(*(int(a) for a in args[1:1 + nvr]))
            nv = int(args[1 + nvr])
            if cmd[0] == "s":
                v = (ctype * (nv + GUARD))(*(conv(a) for a in args[2 + nvr:2 + nvr + nv]))
                status = raw(names[cmd], c, vr, nvr, v, nv)
            else:
                guard = ctype(-7 if ctype is c_int32 else 7).value
                v = (ctype * (nv + GUARD))(*([guard] * (nv + GUARD)))
                status = raw(names[cmd], c, vr, nvr, v, nv)
                if status <= 1:
                    values = [text(ctype(x).value if ctype is not c_double else float(x))
                              for x in v[:nv]]
                if any(x != guard for x in v[nv:]):
                    values.append("overrun")
        elif cmd == "step":
            event, term, early = c_bool(True), c_bool(True), c_bool(True)
            last = c_double(-12345.0)
            status = raw("fmi3DoStep", c, float(args[0]), float(args[1]), False, byref(event),
                         byref(term), byref(early), byref(last))
            values = [str(int(event.value)), str(int(term.value)), str(int(early.value)),
                      repr(last.value)]
        else:
            status = -1
        return status, values

    serve(handle, LOGGED, instances, raw, STATE_CALLS3, c_uint8)


if __name__ == "__main__":
    main(*sys.argv[1:4])
