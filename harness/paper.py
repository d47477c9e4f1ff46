"""What the paper reports, in one place: its damping values, named cells and KE ratios.

R. Fancher et al., "Dependence of the kinetic energy absorption capacity of bistable mechanical
metamaterials on impactor mass and velocity" (docs/model.md, "What the paper reports").
Cells are (log10 M/M0, log10 V/V0); the paper's grid is PAPER_EXPONENTS on both axes.
"""
from __future__ import annotations

from bistable_absorber import DAMPED, UNDAMPED

#: The paper's two chains: eta [N s/m] by name.
DAMPING = {"undamped": UNDAMPED.eta_Ns_per_m, "damped": DAMPED.eta_Ns_per_m}
#: The paper's grid: 0.125-decade steps from 10^-1 to 10^0.75 on both axes.
PAPER_EXPONENTS = tuple(-1.0 + 0.125 * k for k in range(15))

#: (damping, case, log10 M/M0, log10 V/V0 (None: the sweep's best), paper's KE ratio, note)
PAPER_CASES = (
    ("undamped", "best of sweep (Fig. 2a)", None, None, 20.9, "paper: 'up to 21x', cell not named"),
    ("undamped", "worst (Fig. 3a)", -1.0, 0.75, 0.0848, ""),
    ("undamped", "good (Fig. 3b)", -0.625, 0.25, 4.44, ""),
    ("undamped", "poor (Fig. 3c)", 0.75, 0.75, 0.246, ""),
    ("undamped", "nominal M0, V0 (Fig. 2b-e)", 0.0, 0.0, None, "no value reported"),
    ("damped", "best (Fig. 5b)", -0.25, 0.25, 34.58, "paper: also the best of its sweep"),
    ("damped", "best of sweep (Fig. 4a)", None, None, 34.58, "paper: at 10^-0.25, 10^0.25"),
    ("damped", "worst (Fig. 5a)", -1.0, 0.75, 0.2073, ""),
    ("damped", "poor (Fig. 5c)", 0.75, 0.75, None, "no value reported"),
    ("damped", "nominal M0, V0 (Fig. 4b-e)", 0.0, 0.0, None, "no value reported"),
)

#: The paper's KE ratio at a named cell: {(damping, log10 M/M0, log10 V/V0): value}.
PAPER_RATIO = {(d, lm, lv): value for d, _, lm, lv, value, _ in PAPER_CASES
               if lm is not None and value is not None}
