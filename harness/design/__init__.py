"""The robust design search (``python -m harness design``): which material should be built for
the impacts one expects? It finds chain parameters (a chosen subset, within bounds, under the
constraints a real layer has) that minimise a robust measure of what reaches the protected side
over a stated impact distribution, with scipy.optimize.differential_evolution, every candidate's
objective from certified runs (docs/design.md).

Owns:

* ``problem``: what is searched (``DesignProblem``): the parameters and their bounds, the fixed
  and derived ones (total mass and length), the constraints and their violations, the impacts;
* ``measures``: the robust measures (mean, max, p<q>, cvar<q>) and their bootstrap errors;
* ``objective``: one candidate's certified sample values and its objective (``evaluate``);
* ``search``: the seeded, parallel search and its history (``run_search``);
* ``verify``: the best design and the paper's material again, through ``point --uncertainty``
  with the core and the SciPy reference, and their uncertainty (``verify_designs``);
* ``report``: best.json, history.csv, verification.json, the figures; ``command``: the command.

May import: harness.backends, harness.certify, harness.point, harness.sweep, harness.results,
harness.io_checks (a candidate's runs, the rules that certify them, the verification's point
and the local pool's workers, the maps of the best material and the paper's).

This file imports nothing, so that importing one module of the package loads only what that
module needs.
"""
