"""What the absorber's FMI 3.0 build must answer, call by call, for test_fmu3_fuzz.py: the FMI
2.0 oracle (fuzz_oracle.py) where the two standards agree, FMI 3.0's rules where they differ --
written from the FMI 3.0.2 text (sections 2.3 "State Machine and Semantics", 4.2 "State
Machine for Co-Simulation", 2.2.3 status codes, 2.3.1 loggingOn / logMessage) and docs/fmu.md
("The FMI 3.0 build"), not from the FMU's code.

FMI 3.0's differences, as modelled here:

* fmi3EnterInitializationMode carries fmi2SetupExperiment's tolerance, startTime and stopTime
  (the same validity rules as the FMI 2.0 oracle's expect_setup) and is allowed only from
  Instantiated; ``time`` (value reference 0, the independent variable) reads startTime from
  there on and the current communication point after each step; it is never settable.
* Configuration Mode: fmi3EnterConfigurationMode only from Instantiated,
  fmi3ExitConfigurationMode only from ConfigurationMode (back to Instantiated).  There only
  structural parameters may be set (section 2.3.3: "Only for variables with causality =
  structuralParameter"); every other setter is fmi3Error, and so are fmi3EnterInitialization-
  Mode, fmi3DoStep and fmi3Terminate.  fmi3Reset, fmi3SetDebugLogging and the FMU-state
  functions are the calls of the super state FMU State Settable, and Configuration Mode lies
  outside it (the common state machine's figure, state-machines-common-states.svg): fmi3Error
  there too.  Its allowed calls are the setters of structural parameters and
  fmi3ExitConfigurationMode (and fmi3FreeInstance, which is always allowed).
* The structural parameter ``N`` (UInt64, fixed): this build's N is its dimension, so another
  value is fmi3Error wherever it is set (docs/fmu.md).  Its own value changes nothing; it is
  allowed where the standard lets a fixed parameter with initial = exact be set --
  Instantiated, ConfigurationMode and InitializationMode -- and fmi3Error in Step Mode (only
  inputs and tunable parameters there, section 4.2.1) and in Terminated (only getters).
* fmi3Discard from fmi3DoStep: "the FMU is in the same state as before the call" (section
  2.2.3): every variable and output reads back as before the step, ``time`` too, and
  lastSuccessfulTime is the communication point it started from (docs/fmu.md).  FMI 3.0 has
  no stepFailed state: "the computation may continue" and an "advanced importer" may call the
  function again with other arguments, so the instance stays in Step Mode (FMI 2.0's oracle
  goes to stepFailed).
* No event mode, no intermediate update: eventModeUsed = true is refused at instantiation
  (NULL), and a step never asks for event handling, early return or termination.
* Arrays: a getter or setter's nValues must be the number of values its references hold (an
  array of dimension N counts N), or fmi3Error and nothing changes.
* Logging (section 2.3.1): with logging disabled the FMU "must not call logMessage ... except
  for error conditions (fmi3Error, fmi3Fatal)", which it must log whatever loggingOn says
  (docs/fmu.md).  A message with a status below fmi3Error is allowed only in a category that is
  enabled: all of them after loggingOn = true (or fmi3SetDebugLogging(true, 0, NULL)), none
  after loggingOn = false, and per category after fmi3SetDebugLogging with categories;
  ``logAll`` enables every message.  A warning must be logged where its category is enabled
  (a function that does not return fmi3OK must give the reason).
"""
from __future__ import annotations

import math

from fuzz_oracle import (DISCARD, ERROR, FATAL, INIT, INSTANTIATED, OK,  # noqa: F401
                         STEP_COMPLETE, STEP_FAILED, TERMINATED, WARNING, Model)

CONFIG = "configurationMode"
#: the build's log categories (modelDescription order, as the worker numbers them)
CATEGORIES = ("logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal",
              "logAll")
#: the category that says a message of a status is enabled, by status
STATUS_CATEGORY = {WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
                   ERROR: "logStatusError", FATAL: "logStatusFatal"}


class Model3(Model):
    """One FMI 3.0 instance as the standard and the docs say it must be."""

    N: int = 10

    # -- lifecycle -------------------------------------------------------------------------
    def expect_enter3(self, tol_defined, tol, start, stop_defined, stop):
        """fmi3EnterInitializationMode(toleranceDefined, tolerance, startTime, ...)."""
        if self.life != INSTANTIATED:
            return ERROR
        status = self.expect_setup(tol_defined, tol, start, stop_defined, stop)
        if status != OK:
            return status
        self.life = INIT
        self.time = start
        return OK

    def expect_configuration(self, enter: bool):
        if enter and self.life == INSTANTIATED:
            self.life = CONFIG
            return OK
        if not enter and self.life == CONFIG:
            self.life = INSTANTIATED
            return OK
        return ERROR

    def reset(self):
        """fmi3Reset: "the same state as if fmi3Instantiate would have been called"."""
        Model.__init__(self, self.defaults)
        return OK

    # -- values ------------------------------------------------------------------------------
    def expect_set_n(self, value):
        if value != self.N:
            return ERROR
        return OK if self.life in (INSTANTIATED, CONFIG, INIT) else ERROR

    def expect_set_float(self, pairs):
        """fmi3SetFloat64 with nValues right; pairs as Model.expect_set_real's."""
        if self.life == CONFIG:
            return ERROR  # only structural parameters in Configuration Mode
        return self.expect_set_real(pairs)

    # -- stepping ----------------------------------------------------------------------------
    def expect_step3(self, t, h, T_s):
        return self.expect_step(t, h, T_s)

    def after_step(self, status, t, h):
        if status != DISCARD:  # a Discard: as before the call, still in Step Mode
            Model.after_step(self, status, t, h)


def allowed_message(status, category, enabled):
    """Whether a message of ``status`` in ``category`` (an index of CATEGORIES, or 9) may be
    logged with the categories ``enabled`` (a set of names)."""
    if status >= ERROR:
        return True  # error logging is always enabled
    name = CATEGORIES[category] if category < len(CATEGORIES) else None
    return "logAll" in enabled or (name is not None and name in enabled)


def warning_required(enabled):
    return "logAll" in enabled or "logStatusWarning" in enabled


def finite(text_values):
    return all(math.isfinite(float(v)) for v in text_values)
