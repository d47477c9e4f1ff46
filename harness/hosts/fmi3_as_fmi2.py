"""An FMI 3.0 Co-Simulation FMU through the FMI 2.0 calls the harness makes (fmpy).

``Fmu3AsFmu2`` is fmpy's FMU3Slave with the method names of its FMU2Slave that
harness/hosts/fmpy_host.py and the FMU tests use (setupExperiment, setReal, getInteger,
getFMUstate, deSerializeFMUstate, ...), so that one host and one set of tests speak both
versions (tests/fmu: the hostile-input and state tests run against both builds):

* setupExperiment keeps its arguments for fmi3EnterInitializationMode (FMI 3.0 has no
  fmi3SetupExperiment); fmi3Reset forgets them, as fmi2Reset does;
* Real -> Float64, Integer -> Int32 (UInt64 for a structural parameter such as N), with
  nValues the number of values the references hold (an array counts its elements: the FMU
  checks it);
* the FMU's messages go to ``log(status, text)`` (HostedFMU's: its ``messages``).

Statuses are FMI 2.0's and 3.0's alike (OK .. Fatal = 0 .. 4); fmpy raises FMICallException
for a call that returns Discard or worse, in both versions.
"""
from __future__ import annotations

from ctypes import byref

from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64


class Fmu3AsFmu2:
    """fmpy's FMU3Slave (``slave``) behind FMU2Slave's method names (see the module)."""

    fmi_version = 3

    def __init__(self, md, unzipdir: str, instance_name: str, log):
        self.md = md
        self._host_log = log
        self.slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=instance_name)
        by_vr = {v.valueReference: v for v in md.modelVariables}
        starts = {vr: int(v.start) for vr, v in by_vr.items()
                  if v.causality == "structuralParameter" and v.start is not None}
        #: value reference -> (type, number of values)
        self.kinds = {}
        for vr, v in by_vr.items():
            size = 1
            for d in v.dimensions:
                size *= int(d.start) if d.start is not None else starts[d.valueReference]
            self.kinds[vr] = (v.type, size)
        self._experiment = {}
        self.slave.instantiate(loggingOn=True, logMessage=self._log)
        self.component = self.slave.component

    def _log(self, env, status, category, message):
        self._host_log(status, message.decode(errors="replace"))

    def _count(self, vrs) -> int:
        return sum(self.kinds.get(vr, ("", 1))[1] for vr in vrs)

    def _typed(self, vrs) -> str:
        """The FMI 3.0 type an Integer call means for ``vrs``: UInt64 for N, else Int32."""
        types = {self.kinds.get(vr, ("Int32", 1))[0] for vr in vrs}
        return "UInt64" if types == {"UInt64"} else "Int32"

    # -- life cycle ---------------------------------------------------------------------------
    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):
        self._experiment = {"tolerance": tolerance, "startTime": startTime, "stopTime": stopTime}

    def enterInitializationMode(self):
        self.slave.enterInitializationMode(**self._experiment)

    def exitInitializationMode(self):
        self.slave.exitInitializationMode()

    def doStep(self, currentCommunicationPoint, communicationStepSize,
               noSetFMUStatePriorToCurrentPoint=True):
        self.slave.doStep(currentCommunicationPoint, communicationStepSize,
                          noSetFMUStatePriorToCurrentPoint)
        return 0

    def fmi2DoStep(self, component, t, h, no_set_prior):
        """HostedFMU.do_step's direct call: fmi3DoStep's status (raises as fmpy does)."""
        event, terminate, early, last = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
        return self.slave.fmi3DoStep(component, t, h, fmi3Boolean(bool(no_set_prior)),
                                     byref(event), byref(terminate), byref(early), byref(last))

    def setDebugLogging(self, loggingOn, categories):
        self.slave.setDebugLogging(loggingOn, categories)

    def terminate(self):
        return self.slave.terminate()

    def reset(self):
        self._experiment = {}
        return self.slave.reset()

    def freeInstance(self):
        self.slave.freeInstance()

    # -- values -------------------------------------------------------------------------------
    def getReal(self, vr):
        return self.slave.getFloat64(list(vr), self._count(vr))

    def setReal(self, vr, value):
        self.slave.setFloat64(list(vr), list(value))

    def getInteger(self, vr):
        if self._typed(vr) == "UInt64":
            return self.slave.getUInt64(list(vr), self._count(vr))
        return self.slave.getInt32(list(vr), self._count(vr))

    def setInteger(self, vr, value):
        if self._typed(vr) == "UInt64":
            return self.slave.setUInt64(list(vr), list(value))
        self.slave.setInt32(list(vr), list(value))

    def getBoolean(self, vr):
        return self.slave.getBoolean(list(vr), self._count(vr))

    def setBoolean(self, vr, value):
        self.slave.setBoolean(list(vr), list(value))

    # -- FMU states ---------------------------------------------------------------------------
    def getFMUstate(self):
        return self.slave.getFMUState()

    def setFMUstate(self, state):
        self.slave.setFMUState(state)

    def freeFMUstate(self, state):
        self.slave.freeFMUState(state)

    def serializeFMUstate(self, state) -> bytes:
        return self.slave.serializeFMUState(state)

    def deSerializeFMUstate(self, data: bytes, state=None):
        return self.slave.deserializeFMUState(data, state)

    # FMU2Slave's raw state calls (the tests' byref calls): FMI 3.0's have the same arguments
    def fmi2GetFMUstate(self, component, state):
        return self.slave.fmi3GetFMUState(component, state)

    def fmi2SerializedFMUstateSize(self, component, state, size):
        return self.slave.fmi3SerializedFMUStateSize(component, state, size)

    def fmi2SerializeFMUstate(self, component, state, buffer, size):
        from ctypes import POINTER, cast
        from fmpy.fmi3 import fmi3Byte
        return self.slave.fmi3SerializeFMUState(component, state, cast(buffer, POINTER(fmi3Byte)),
                                                size)
