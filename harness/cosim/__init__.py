"""System-level co-simulation: the absorber FMU coupled to a drop-tower carriage FMU (issue 6).

The system (positions from the instant of impact, positive away from the wall; gravity g
toward the wall):

    wall - chain (N layers) - Hertz contact - striker (M) - suspension (k_s, c_s) - carriage (Mc)

The stiff Hertz contact stays inside the absorber FMU, which integrates it adaptively; the
two FMUs are joined through the soft suspension only:

    absorber  (BistableAbsorber.fmu, built with the F_ext port)
        in:  F_ext        [N]    force on the striker (= impactor), positive away from the wall
        out: y_impactor   [m], v_impactor [m/s]
    carriage  (DropCarriage.fmu, fmu_src/carriage/DropCarriage.py)
        in:  y_striker    [m], v_striker [m/s]
        out: F_striker    [N]    k_s (y_c - y_s) + c_s (v_c - v_s) - M g

One module per job:

* ``scenario``: ``Scenario``, the example's parameters (one place);
* ``system_ode``: ``monolithic``, the same system as ONE ODE, integrated by SciPy's solve_ivp
  (DOP853, tight tolerance, contact changes located by terminal events). Its right-hand side
  is written there from docs/model.md and imports none of the absorber core's equations: it is an
  independent check;
* ``fmus``: ``build_absorber``, ``build_carriage``, ``build_fmus`` (through
  harness.fmu.build.build);
* ``master``: ``CoSimulation``, a fixed-step master on harness/hosts/fmpy_host.py (Jacobi or
  Gauss-Seidel, inputs held over a communication step, rollback through fmi2Get/SetFMUstate
  when a step is discarded or, optionally, when the interface force jumps too much; the peak
  contact force refined to its continuous-time maximum by replay);
* ``ports``: ``Port``, ``FORCE``, ``KINEMATIC``: the two coupling ports' build options, start
  values and connections (one owner of the wiring recipe, used by both masters);
* ``libcosim_master``: ``run_libcosim``, the example in libcosim's fixed-step master
  (libcosimpy, a fresh process per run);
* ``study``: ``error_vs_step``, ``recommend_step``, ``compare``: the error-vs-step study behind
  docs/results/figures/cosim_error_vs_step.png;
* ``port_study``: ``port_study``, ``convergence_orders``: both ports in both masters against
  the step (docs/results/figures/cosim_ports_error_vs_step.png);
* ``plots``: its figures;
* ``command``: the ``cosim`` sub-command of ``python -m harness`` (``register``).

May import: harness.fmu, harness.hosts, harness.io_checks (the two FMUs' build, the host the
master runs them on).
"""
from ..hosts.fmpy_host import FMUError, HostedFMU
from .command import _cmd_cosim, _fmus, register
from .fmus import build_absorber, build_carriage, build_fmus
from .libcosim_master import run_libcosim
from .master import DEFAULT_METHOD, DEFAULT_SAMPLE_DT, METHODS, ORDERS, CoSimulation
from .plots import plot_error_vs_step, plot_histories, plot_port_error_vs_step
from .port_study import COMBINATIONS, MASTERS, convergence_orders, port_study, recommend
from .ports import FORCE, KINEMATIC, PORTS, Port, port, port_of
from .scenario import Scenario
from .study import (DEFAULT_STEPS, QUANTITIES, RECOMMENDED_STEP_S, SCHEMES, compare, error_vs_step,
                    recommend_step)
from .system_ode import _System, monolithic

#: The host of one FMU (harness/hosts/fmpy_host.py), under this package's former name for it.
Slave = HostedFMU

__all__ = ["COMBINATIONS", "DEFAULT_METHOD", "DEFAULT_SAMPLE_DT", "DEFAULT_STEPS", "FORCE",
           "KINEMATIC", "MASTERS", "METHODS", "ORDERS", "PORTS", "Port", "QUANTITIES",
           "RECOMMENDED_STEP_S", "SCHEMES", "CoSimulation", "FMUError", "convergence_orders",
           "plot_port_error_vs_step", "port", "port_of", "port_study", "recommend", "run_libcosim",
           "Scenario", "Slave", "_System", "_cmd_cosim", "_fmus", "build_absorber",
           "build_carriage", "build_fmus", "compare", "error_vs_step", "monolithic",
           "plot_error_vs_step", "plot_histories", "recommend_step", "register"]
