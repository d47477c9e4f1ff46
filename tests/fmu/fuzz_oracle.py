"""What the absorber FMU must answer, call by call: FMI 2.0 Co-Simulation's state machine
(section 4.2.4), its status rules (section 2.1.3: fmi2Error for a call out of order or a value
refused, fmi2Discard for a step that cannot complete, fmi2Warning for an input no longer read)
and the value rules docs/fmu.md states -- written here from the standard and the docs, not from
the FMU's code, for test_fmu_fuzz.py's state machine.

A model instance (``Model``) holds what the FMU's variables must read back bit for bit and where
the instance is in its life; each ``expect_*`` returns the status a call must give and changes
the model as the call must change the instance.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
INSTANTIATED, INIT, STEP_COMPLETE, STEP_FAILED, TERMINATED = (
    "instantiated", "initializationMode", "stepComplete", "stepFailed", "terminated")

#: The defaults of the variables the fuzzer sets (README, docs/model.md: the paper's chain;
#: M's, the nominal M0, depends on N: the test reads it)
DEFAULTS = {"eta": 0.0, "b2": 11870000.0, "b3": 1524000000.0, "tolerance": 1e-12,
            "M": None, "V": 3.5900708828760446,
            # the kinematic port's (README: --drive-input): its suspension, a body at rest
            "k_drive": 2.0e4, "c_drive": 4.0, "F_ext": 0.0, "y_drive": 0.0, "v_drive": 0.0,
            "a_drive": 0.0}
#: inputs read at every step: any finite number, at any time a value may be set
FREE_INPUTS = ("F_ext", "y_drive", "v_drive", "a_drive")
B1 = 22570.0
#: the run span without a stop time, in the paper's duration T_s (docs/fmu.md)
SPAN_MAX_T_S = 1e4
#: the loosest tolerance at which a step of the fuzzer's impacts must complete; looser ones
#: may end in fmi2Discard (an error estimate the integrator cannot meet)
RTOL_ALWAYS_COMPLETES = 1e-3


def valid_alone(name, value) -> bool:
    """Whether ``value`` is valid for ``name`` by itself (README's table)."""
    if not math.isfinite(value):
        return False
    if name == "M":
        return 1e-6 <= value <= 1e3
    if name == "V":
        return 0.0 <= value <= 1e3
    if name == "tolerance":
        return 1e-16 <= value < 1.0
    if name in ("eta", "k_drive", "c_drive"):
        return value >= 0.0
    if name == "b3":
        return value > 0.0
    return True  # b2: any finite number alone


def bistable(b2, b3) -> bool:
    """The spring law's condition (docs/model.md): a snap and a second stable point."""
    return b2 * b2 > 4.0 * B1 * b3


@dataclass
class Model:
    """One instance as the standard and the docs say it must be."""
    defaults: dict
    life: str = INSTANTIATED
    values: dict = None
    tolerance_set: bool = False  # the parameter `tolerance` set since the last reset
    setup_tol: float | None = None
    start: float = 0.0
    stop: float | None = None
    time: float = 0.0
    rtol: float | None = None  # the tolerance the run uses, from fmi2ExitInitializationMode

    def __post_init__(self):
        if self.values is None:
            self.values = dict(self.defaults)

    def copy(self):
        return copy.deepcopy(self)

    # -- calls ---------------------------------------------------------------------------
    def expect_setup(self, tol_defined, tol, start, stop_defined, stop):
        if self.life != INSTANTIATED or not math.isfinite(start):
            return ERROR
        if tol_defined and not (math.isfinite(tol) and 1e-16 <= tol < 1.0):
            return ERROR
        if stop_defined and not (math.isfinite(stop) and stop > start):
            return ERROR
        self.setup_tol = tol if tol_defined else None
        self.start, self.stop = start, (stop if stop_defined else None)
        return OK

    def expect_enter(self):
        if self.life != INSTANTIATED:
            return ERROR
        self.life = INIT
        return OK

    def expect_exit(self, T_s):
        if self.life != INIT:
            return ERROR
        if self.stop is not None and self.stop - self.start > SPAN_MAX_T_S * T_s:
            return ERROR  # a run span past the bound: refused, still in initialisation
        self.rtol = (self.values["tolerance"] if self.tolerance_set or self.setup_tol is None
                     else self.setup_tol)
        self.life, self.time = STEP_COMPLETE, self.start
        return OK

    def expect_terminate(self):
        if self.life not in (STEP_COMPLETE, STEP_FAILED):
            return ERROR
        self.life = TERMINATED
        return OK

    def reset(self):
        """fmi2Reset: back to a new instance (FMI 2.0: as after fmi2Instantiate)."""
        self.__init__(self.defaults)
        return OK

    def expect_set_real(self, pairs):
        """pairs: (name, value), name None for a variable that cannot be set or is unknown."""
        if self.life not in (INSTANTIATED, INIT, STEP_COMPLETE):
            return ERROR
        if any(name is None for name, _ in pairs):
            return ERROR
        started = self.life == STEP_COMPLETE
        status, new = OK, dict(self.values)
        for name, value in pairs:
            if name in FREE_INPUTS:
                if not valid_alone(name, value):
                    return ERROR
                new[name] = value  # read at the next step, before and after initialisation
                continue
            if name in ("M", "V"):
                if not valid_alone(name, value):
                    return ERROR
                if started:
                    status = max(status, WARNING if value != self.values[name] else OK)
                    continue  # read once, at the impact: the value in use stays
            elif started:  # a parameter after initialisation: only the value in use
                in_use = self.rtol if name == "tolerance" else self.values[name]
                if value != in_use:
                    return ERROR
                continue
            elif not valid_alone(name, value):
                return ERROR
            new[name] = value
        if not started and {"b2", "b3"} & {n for n, _ in pairs} and not bistable(new["b2"], new["b3"]):
            return ERROR  # valid alone, not together: refused where set
        self.values = new
        if not started and any(n == "tolerance" for n, _ in pairs):
            self.tolerance_set = True
        return status

    def expect_step(self, t, h, T_s):
        """The status fmi2DoStep(t, h) must give: a set of the allowed ones."""
        if self.life != STEP_COMPLETE or not (math.isfinite(t) and math.isfinite(h)) or h <= 0:
            return {ERROR}
        if abs(t - self.time) > 1e-12 * max(1.0, abs(self.time)):
            return {ERROR}
        end = t + h - self.start
        if self.stop is not None and end > (self.stop - self.start) * (1 + 1e-12) + 1e-300:
            return {ERROR}  # past stopTime: FMI 2.0 section 2.1.6
        if end > SPAN_MAX_T_S * T_s:
            return {ERROR}
        return {OK, DISCARD} if self.rtol >= RTOL_ALWAYS_COMPLETES else {OK}

    def after_step(self, status, t, h):
        if status == OK:
            self.time = t + h
        elif status == DISCARD:
            self.life = STEP_FAILED
