"""The independent solvers: the numbers the core and the FMU are checked against.

Owns:

* ``chain``: the reference's own chain, written from docs/model.md (equations of motion,
  Jacobian, energy, state vector; ``chain_for_scene``);
* ``scipy_reference``: one impact through scipy.integrate.solve_ivp on that chain, with its
  continuous-time maximum KE (``simulate_reference``, ``reference_ke_ratio``; the backend
  ``point --backend reference`` runs);
* ``ode45``: MATLAB's ode45 re-implemented step for step in numpy (Dormand-Prince 5(4), MATLAB's
  error norm, step control and Refine output) on the same chain (``ode45_ke_ratio``; the
  backend ``point --backend ode45`` runs), what the paper's authors ran.

May import: nothing else of the harness (independent by design: neither the project's core,
bistable_absorber, nor any other harness module, so that a check against it is a check).

This file imports nothing, so that importing one module of the package loads only what that
module needs.
"""
