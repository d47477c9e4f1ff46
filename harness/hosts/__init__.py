"""Hosting an FMU: running a built FMU in a host process, through fmpy or a plain C host.

Owns:

* ``fmpy_host``: the harness's one fmpy host for FMI 2.0 Co-Simulation FMUs (``HostedFMU``,
  ``shared_host``), its statuses and its one error type (``FMUError``);
* ``fmu_backend``: the absorber FMU on that host (``AbsorberFMU``, ``fmu_pair``: both materials
  of one impact), the backend ``point --backend fmu`` and the FMU sweeps run;
* ``chost`` with ``chost_env``: the project's C host (``c_host/fmi2_host.c``, shipped with the
  package), compiled and run on an FMU, and the environment a C host needs.

May import: harness.fmu (where the default FMUs are, the build command a message names).

This file imports nothing, so that importing one module of the package loads only what that
module needs.
"""
