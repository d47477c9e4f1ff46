"""The paper's results, reproduced: our values beside what the paper reports (harness/paper.py),
from the sweeps (``table``, ``figures``, ``sensitivity``).

Owns:

* ``table``: the paper's reported KE ratios beside ours: certified, as local distributions, in
  the paper's other reading and through MATLAB's ode45 (docs/results/table.md);
* ``figures``: the paper's Fig. 2-5 from our sweeps and histories, the maps drawn by
  ``figure_maps`` (the KE-ratio maps and the plotting helpers every figure uses);
* ``sensitivity``: the paper's named cells against tolerance and input uncertainty.

May import: harness.sweep, harness.certify, harness.paper, harness.io_checks (the sweeps it
reads, the rules that certify a value, the paper's numbers); nothing imports it but the
command line and the design search (which draws its maps with ``figure_maps``).

The paper's own numbers are not here but in harness/paper.py, a leaf below every package: the
sweep reads the paper's grid from it, and this package reads the sweeps, so the two in one
package would import each other.

This file imports nothing, so that importing one module of the package loads only what that
module needs.
"""
