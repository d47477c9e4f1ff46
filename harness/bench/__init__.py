"""Measuring speed: what a run costs and where the time goes (``python -m harness bench``,
``startup``, ``precision-floor``). Speed is measured here, never asserted in tests.

Owns:

* ``command``: the ``bench`` command, which runs one of the measurements below;
* ``conditions``: the impacts the bench times (three of the paper's named cells);
* ``work_precision``: speed against error for the core, the FMU and SciPy's solvers (the
  default ``bench``), drawn by ``plot``; ``baseline``: another checkout's core timed beside
  this one (``--baseline``);
* ``step_profile`` with ``flops``: one core step part by part, and the machine's flop rate
  (``--profile-step``); ``fmu_profile``: each FMI call of a run against the core's run
  (``--profile-fmu``); ``comm_step``: what one communication step costs a master through
  fmpy (``--comm-step``); ``sweep_recheck``: the committed sweeps rerun with this core
  (``--recheck-sweeps``);
* ``startup``: the cost of a first run in a new process (``startup``);
* ``precision_floor``: where tightening the tolerance stops helping (``precision-floor``).

May import: harness.fmu, harness.hosts, harness.reference, harness.backends, harness.paper
(what it times, and the cells it times them at); nothing imports it but the command line.

This file imports nothing, so that importing one module of the package loads only what that
module needs.
"""
