"""The harness's one fmpy host for FMI 2.0 Co-Simulation FMUs (a thin layer over FMU2Slave; an
FMI 3.0 one through the same calls: harness/hosts/fmi3_as_fmi2.py).

    fmu = HostedFMU("dist/BistableAbsorber.fmu", "absorber")   # extract once, instantiate
    fmu.start(0.0, 0.01, tolerance=1e-12, integers={"material": 0}, reals={"M": 0.05, "V": 2.0})
    status = fmu.do_step(0.0, 1e-3)              # Fmi2Status.OK, .Warning or .Discard
    fmu.get("KE_mid_max", "energy_error")        # by variable name
    fmu.close()                                  # terminate, free, remove the extraction

In the spirit of fmpy/simulation.py, without its loop: the callers (``fmu_backend.AbsorberFMU``,
the runs of the sweeps; ``harness.cosim``'s master) own the stepping. What this module owns:

* extracting an FMU once, and removing the extracted folder again: on ``close()``, and at
  process exit for hosts still open (fmpy's ``extract`` leaves its folders in the temporary
  directory for ever). Safe at exit: a loaded library stays mapped when its file is removed,
  and the handler is registered before the first FMU is instantiated, so it runs after the
  exit handlers the FMUs register themselves (atexit runs last-registered first);
* instantiation with a logger that collects the FMU's messages as ``(Fmi2Status, text)``;
* set/get by variable name, fmi2SetupExperiment and initialisation, fmi2DoStep returning its
  status, fmi2Get/Set/FreeFMUstate, reset, terminate and free;
* ONE error type, ``FMUError``: a failed call raises it with the function's name, its status
  (an ``Fmi2Status``) and the FMU's last messages as one line. Two subclasses say what kind of
  failure it is to the command line (harness/cli.py turns both into one-line user errors):
  ``FMUInputError`` (also a ValueError): the FMU refused a value it was given (fmi2Error from a
  set or setup call); ``FMUIntegrationError`` (also the core's IntegrationError): the FMU's
  integrator could not complete a step (fmi2Discard from fmi2DoStep, where the caller cannot
  take a discard);
* ``shared_host``: one instance per FMU file and process (pythonfmu FMUs share the host's
  interpreter: loading one library once and reusing it with fmi2Reset is what works).
"""
from __future__ import annotations

import ast
import atexit
import re
import shutil
import tempfile
import zipfile
from ctypes import byref
from enum import IntEnum
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2False, fmi2True, free)

from bistable_absorber.simulation import IntegrationError


class Fmi2Status(IntEnum):
    """fmi2Status (FMI 2.0, section 2.1.3)."""
    OK = 0
    Warning = 1
    Discard = 2
    Error = 3
    Fatal = 4
    Pending = 5


def fmi2_status(value) -> Fmi2Status | int:
    """``value`` as an Fmi2Status; an illegal code stays the int it is."""
    try:
        return Fmi2Status(int(value))
    except ValueError:
        return int(value)


class FMUError(RuntimeError):
    """An FMI call failed; the message carries the FMU's log (one line).

    ``function``: the FMI function (e.g. "fmi2DoStep"), ``status``: what it returned
    (an Fmi2Status), ``log``: the FMU's messages that came with it, as one line."""

    def __init__(self, message: str, function: str | None = None, status: int | None = None,
                 log: str = ""):
        super().__init__(message)
        self.function = function
        self.status = None if status is None else fmi2_status(status)
        self.log = log


class FMUInputError(FMUError, ValueError):
    """The FMU refused a value it was given (fmi2Error from a set or setup call): a user error."""


class FMUIntegrationError(FMUError, IntegrationError):
    """The FMU's integrator could not complete a step (fmi2Discard from fmi2DoStep)."""


#: FMI calls that hand the FMU values; fmi2Error from them means a value was refused.
INPUT_CALLS = ("fmi2SetupExperiment", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
               "fmi2SetString")
#: How many of the latest messages an FMUError's one-line log shows.
LOG_TAIL = 5


def log_text(message: str) -> str:
    """One FMU log message as one line. pythonfmu logs an exception the slave raised as
    "[setReal] PyObject_CallMethod\nValueError('text')": that becomes "text"."""
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    if lines and "PyObject_CallMethod" in lines[0]:
        lines = lines[1:]
    text = " ".join(lines)
    m = re.fullmatch(r"\w+\((.*)\)", text)
    if m:
        try:
            inner = ast.literal_eval(m.group(1))
        except (ValueError, SyntaxError):
            inner = None
        if isinstance(inner, str):
            text = inner
    return text


def check_fmu_file(path, hint: str | None = None) -> Path:
    """``path`` as a Path if it is an FMU file; FileNotFoundError or ValueError naming it and
    what to do (``hint``; default: build one, with the command that does it here) if not."""
    if hint is None:
        from ..fmu.build import build_command
        hint = f"give a .fmu built by `{build_command()}`"
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"FMU {path} does not exist: {hint}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"FMU {path} is not an FMU (not a zip archive): {hint}")
    with zipfile.ZipFile(path) as zf:
        if "modelDescription.xml" not in zf.namelist():
            raise ValueError(f"FMU {path} is not an FMU (a zip archive without "
                             f"modelDescription.xml): {hint}")
    return path


# -- extraction folders: removed on close, and at exit for the hosts still open -----------------
_EXTRACTED: set[str] = set()
_exit_handler = {"registered": False}


def _remove_extractions() -> None:
    for folder in list(_EXTRACTED):
        shutil.rmtree(folder, ignore_errors=True)
        _EXTRACTED.discard(folder)


def _extract(path: Path, model_identifier: str) -> str:
    if not _exit_handler["registered"]:  # before any FMU registers its own exit handlers
        _exit_handler["registered"] = True
        atexit.register(_remove_extractions)
    folder = tempfile.mkdtemp(prefix=f"fmu_{model_identifier}_")
    _EXTRACTED.add(folder)
    try:
        return str(extract(str(path), unzipdir=folder))
    except BaseException:
        _remove_folder(folder)
        raise


def _remove_folder(folder: str) -> None:
    shutil.rmtree(folder, ignore_errors=True)
    _EXTRACTED.discard(folder)


class HostedFMU:
    """One FMI 2.0 Co-Simulation FMU, extracted once and instantiated once in this process.

    ``fmu`` is fmpy's FMU2Slave (for the calls this layer does not wrap), ``vr`` the value
    references by variable name, ``messages`` the FMU's log since the last ``start`` as
    (Fmi2Status, text). A failed call raises FMUError (see the module's docstring)."""

    def __init__(self, path: str | Path, instance_name: str):
        self.path = check_fmu_file(path)
        self.md = read_model_description(str(self.path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.model_identifier = self.md.coSimulation.modelIdentifier
        self.unzipdir = _extract(self.path, self.model_identifier)
        self.messages: list[tuple[Fmi2Status | int, str]] = []
        self._logger = fmi2CallbackLoggerTYPE(self._log)  # keep a reference: C holds it
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = self._logger
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:  # fmpy's proxy expands printf-style arguments of the variadic logger
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(callbacks))
        except Exception:
            pass
        self._callbacks = callbacks
        try:
            if self.md.fmiVersion.startswith("3"):  # FMI 3.0: FMU3Slave, FMU2Slave's calls
                from .fmi3_as_fmi2 import Fmu3AsFmu2
                self.fmu = Fmu3AsFmu2(self.md, self.unzipdir, instance_name,
                                      lambda status, text: self.messages.append(
                                          (fmi2_status(status), text)))
            else:
                self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                     modelIdentifier=self.model_identifier,
                                     instanceName=instance_name)
                self.fmu.instantiate(callbacks=callbacks, loggingOn=True)
        except BaseException:
            _remove_folder(self.unzipdir)
            raise
        self.initialised = False  # since the last reset: start() resets first

    def _log(self, env, instance, status, category, message):
        self.messages.append((fmi2_status(status), message.decode(errors="replace")))

    # -- errors -------------------------------------------------------------------------------
    def log_line(self, last: int | None = LOG_TAIL) -> str:
        """The latest ``last`` messages (all: None) as one line."""
        shown = self.messages if last is None else self.messages[-last:]
        return "; ".join(log_text(m) for _, m in shown)

    def error(self, function: str, status: int, cause: BaseException | None = None) -> FMUError:
        """The FMUError for ``function`` having returned ``status``, with the FMU's log."""
        status = fmi2_status(status)
        log = self.log_line()
        label = status.name.lower() if isinstance(status, Fmi2Status) else "illegal return code"
        call = str(cause) if cause is not None else f"{function} failed with status {int(status)} ({label})."
        if status == Fmi2Status.Error and function in INPUT_CALLS:
            return FMUInputError(f"the FMU {self.path.name} refused a value ({function}): "
                                 f"{log or call}", function, status, log)
        if status == Fmi2Status.Discard and function == "fmi2DoStep":
            return FMUIntegrationError(f"the FMU {self.path.name} discarded a step: {log or call}",
                                       function, status, log)
        return FMUError(f"the FMU {self.path.name}: {call}: {log}", function, status, log)

    def _failed(self, exc: FMICallException) -> FMUError:
        return self.error(exc.function, exc.status, exc)

    # -- values by name -----------------------------------------------------------------------
    def set(self, **values) -> None:
        """fmi2SetReal by variable name."""
        try:
            self.fmu.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])
        except FMICallException as exc:
            raise self._failed(exc) from exc

    def set_integers(self, **values) -> None:
        """fmi2SetInteger by variable name, one call per variable."""
        try:
            for k, v in values.items():
                self.fmu.setInteger([self.vr[k]], [int(v)])
        except FMICallException as exc:
            raise self._failed(exc) from exc

    def get(self, *names) -> list[float]:
        """fmi2GetReal by variable name."""
        try:
            return self.fmu.getReal([self.vr[k] for k in names])
        except FMICallException as exc:
            raise self._failed(exc) from exc

    def get_integers(self, *names) -> list[int]:
        """fmi2GetInteger by variable name."""
        try:
            return self.fmu.getInteger([self.vr[k] for k in names])
        except FMICallException as exc:
            raise self._failed(exc) from exc

    # -- life cycle ---------------------------------------------------------------------------
    def start(self, start: float, stop: float, tolerance: float | None = None, reals=None,
              integers=None) -> None:
        """fmi2Reset if initialised since the last reset; clear the log; fmi2SetupExperiment;
        the integer values (one call each), then the reals (one call); initialise."""
        if self.initialised:
            self.reset()
        self.messages.clear()
        try:
            self.fmu.setupExperiment(tolerance=tolerance, startTime=start, stopTime=stop)
        except FMICallException as exc:
            raise self._failed(exc) from exc
        self.set_integers(**(integers or {}))
        if reals:
            self.set(**reals)
        try:
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        except FMICallException as exc:
            raise self._failed(exc) from exc
        self.initialised = True

    def do_step(self, t: float, h: float, no_set_fmu_state_prior: bool = False) -> Fmi2Status:
        """fmi2DoStep from t over h: Fmi2Status.OK, Warning or Discard (the FMU did not complete
        the step; roll back or give up); FMUError on Error, Fatal or Pending."""
        fmu = self.fmu
        try:
            return Fmi2Status(fmu.fmi2DoStep(fmu.component, t, h,
                                             fmi2True if no_set_fmu_state_prior else fmi2False))
        except FMICallException as exc:
            if exc.status == Fmi2Status.Discard:
                return Fmi2Status.Discard
            raise self._failed(exc) from exc

    def reset(self) -> None:
        """fmi2Reset: back to the state after instantiation."""
        try:
            self.fmu.reset()
        except FMICallException as exc:
            raise self._failed(exc) from exc
        finally:
            self.initialised = False

    def terminate(self) -> None:
        try:
            self.fmu.terminate()
        except FMICallException as exc:
            raise self._failed(exc) from exc

    def close(self) -> None:
        """fmi2Terminate (its failure ignored), fmi2FreeInstance, remove the extraction."""
        try:
            self.fmu.terminate()
        except Exception:
            pass
        try:
            self.fmu.freeInstance()
        finally:
            _remove_folder(self.unzipdir)

    # -- FMU state ----------------------------------------------------------------------------
    def get_state(self):
        try:
            return self.fmu.getFMUstate()
        except FMICallException as exc:
            raise self._failed(exc) from exc

    def set_state(self, state) -> None:
        try:
            self.fmu.setFMUstate(state)
        except FMICallException as exc:
            raise self._failed(exc) from exc

    def free_state(self, state) -> None:
        try:
            self.fmu.freeFMUstate(state)
        except FMICallException as exc:
            raise self._failed(exc) from exc


_SHARED: dict[tuple[type, str], HostedFMU] = {}


def shared_host(path: str | Path, instance_name: str, cls: type = HostedFMU) -> HostedFMU:
    """The process's instance of ``cls`` for this FMU file (created on first use, then reused:
    a later ``instance_name`` is not applied)."""
    key = (cls, str(Path(path).resolve()))
    if key not in _SHARED:
        _SHARED[key] = cls(key[1], instance_name)
    return _SHARED[key]
