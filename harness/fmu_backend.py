"""Drive the absorber FMU through fmpy: extract once, instantiate once, fmi2Reset between runs.

    fmu = AbsorberFMU()                      # dist/BistableAbsorber.fmu by default
    res = fmu.run(M, V, material="bistable", eta=0.0, rtol=1e-12)
    res["KE_mid_max"], res["energy_error"]

(fmpy and the FMU's Python share one interpreter per process; one instance per process is
reused for every run, which also avoids loading the FMU's library twice.)
"""
from __future__ import annotations

import ast
import math
import re
import shutil
import zipfile
from pathlib import Path

from fmpy import extract, read_model_description
from ctypes import byref

from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)

from bistable_absorber import UNDAMPED
from bistable_absorber.simulation import IntegrationError

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_FMU = ROOT / "dist" / "BistableAbsorber.fmu"
MATERIAL_CODE = {"bistable": 0, "linear": 1}


class FMUError(RuntimeError):
    """An FMI call failed; the message carries the FMU's log (one line)."""

    def __init__(self, message: str, function: str | None = None, status: int | None = None,
                 log: str = ""):
        super().__init__(message)
        self.function, self.status, self.log = function, status, log


class FMUInputError(FMUError, ValueError):
    """The FMU refused a value it was given (fmi2Error from a set or setup call): a user error."""


class FMUIntegrationError(FMUError, IntegrationError):
    """The FMU's integrator could not complete a step (fmi2Discard from fmi2DoStep)."""


#: FMI calls that hand the FMU values; fmi2Error from them means a value was refused.
_INPUT_CALLS = ("fmi2SetupExperiment", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean",
                "fmi2SetString")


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


def check_fmu_file(path, hint: str = "give a .fmu built by `python build_fmu.py`") -> Path:
    """``path`` as a Path if it is an FMU file; FileNotFoundError or ValueError naming it and
    what to do (``hint``) if not."""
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


class AbsorberFMU:
    """One extracted, instantiated absorber FMU, reused for many runs."""

    def __init__(self, path: str | Path | None = None, instance_name: str = "absorber"):
        self.path = check_fmu_file(path or DEFAULT_FMU)
        self.md = read_model_description(str(self.path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzipdir = extract(str(self.path))
        self.messages: list[tuple[int, str]] = []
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
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(callbacks=callbacks, loggingOn=True)
        self.n_layers = int(self.fmu.getInteger([self.vr["N"]])[0])

    def _log(self, env, instance, status, category, message):
        self.messages.append((int(status), message.decode(errors="replace")))

    def close(self) -> None:
        try:
            self.fmu.terminate()
        except Exception:
            pass
        self.fmu.freeInstance()
        shutil.rmtree(self.unzipdir, ignore_errors=True)

    # -- one run --------------------------------------------------------------------
    def run(self, mass_kg: float, velocity_m_per_s: float, material: str = "bistable",
            eta: float = 0.0, rtol: float | None = None, stop_time: float | None = None,
            step_size: float | None = None, outputs=("KE_mid_max", "energy_error"),
            layer_mass_kg: float | None = None) -> dict:
        """Initialise, step to stop_time (default T_s) with step_size (default: one step),
        read the outputs, and fmi2Reset. Raises FMUError with the FMU's log on failure.
        layer_mass_kg sets the FMU's parameter m (default: the FMU's own, 0.011 kg)."""
        fmu, vr = self.fmu, self.vr
        if stop_time is None:
            stop_time = UNDAMPED.with_(n_layers=self.n_layers).T_s_s
        step_size = stop_time if step_size is None else step_size
        self.messages.clear()
        try:
            fmu.setupExperiment(tolerance=rtol, startTime=0.0, stopTime=stop_time)
            fmu.setInteger([vr["material"]], [MATERIAL_CODE[material]])
            fmu.setReal([vr["eta"], vr["M"], vr["V"]], [eta, mass_kg, velocity_m_per_s])
            if layer_mass_kg is not None:
                fmu.setReal([vr["m"]], [layer_mass_kg])
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            n_steps = max(1, int(math.ceil(stop_time / step_size - 1e-9)))
            t = 0.0
            for k in range(n_steps):
                h = min(step_size, stop_time - t) if k < n_steps - 1 else stop_time - t
                fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                t += h
            values = dict(zip(outputs, fmu.getReal([vr[name] for name in outputs])))
        except Exception as exc:
            log = "; ".join(log_text(msg) for _, msg in self.messages)
            try:
                fmu.reset()
            except Exception:
                pass
            function, status = getattr(exc, "function", None), getattr(exc, "status", None)
            if status == 3 and function in _INPUT_CALLS:
                raise FMUInputError(f"the FMU {self.path.name} refused a value ({function}): "
                                    f"{log or exc}", function, status, log) from exc
            if status == 2 and function == "fmi2DoStep":
                raise FMUIntegrationError(f"the FMU {self.path.name} discarded a step: {log or exc}",
                                          function, status, log) from exc
            raise FMUError(f"{exc}: {log}", function, status, log) from exc
        fmu.reset()
        return values


def build_fmu_module():
    """The repository's build_fmu.py as a module (it lives at the top level, not in a package)."""
    import importlib.util
    import sys
    if "build_fmu" not in sys.modules:
        spec = importlib.util.spec_from_file_location("build_fmu", ROOT / "build_fmu.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["build_fmu"] = module
        spec.loader.exec_module(module)
    return sys.modules["build_fmu"]


_INSTANCES: dict[str, AbsorberFMU] = {}


def shared_fmu(fmu_path=None) -> AbsorberFMU:
    """The process's instance for this FMU path (created on first use)."""
    key = str(Path(fmu_path or DEFAULT_FMU).resolve())
    if key not in _INSTANCES:
        _INSTANCES[key] = AbsorberFMU(key)
    return _INSTANCES[key]


def fmu_pair(mass_kg: float, velocity_m_per_s: float, eta: float = 0.0, rtol: float = 1e-12,
             fmu_path=None, layer_mass_kg: float | None = None,
             stop_time: float | None = None) -> dict:
    """Both materials through the FMU; the same keys as bistable_absorber.scene.impact_pair."""
    fmu = shared_fmu(fmu_path)
    runs = {mat: fmu.run(mass_kg, velocity_m_per_s, mat, eta=eta, rtol=rtol,
                         layer_mass_kg=layer_mass_kg, stop_time=stop_time)
            for mat in ("bistable", "linear")}
    b, lin = runs["bistable"]["KE_mid_max"], runs["linear"]["KE_mid_max"]
    return {"ke_mid_max_bistable": b, "ke_mid_max_linear": lin,
            "energy_error": max(r["energy_error"] for r in runs.values())}
