"""The impacts the bench times: three of the paper's named cells (harness/paper.py), shared by
the work-precision diagrams (work_precision.py) and the FMU profile (fmu_profile.py).

nominal         M0, V0, undamped
worst_undamped  (10^-1, 10^0.75), undamped (Fig. 3a)
damped_best     (10^-0.25, 10^0.25), damped (Fig. 5b)
"""
from __future__ import annotations

from bistable_absorber import UNDAMPED

from ..paper import DAMPING, PAPER_CASES


def _cell(damping: str, case_prefix: str) -> tuple:
    """(M/M0, V/V0, eta) of one of the paper's named cases (harness/paper.py)."""
    for d, case, lm, lv, _, _ in PAPER_CASES:
        if d == damping and case.startswith(case_prefix):
            return 10.0 ** lm, 10.0 ** lv, DAMPING[d]
    raise KeyError(case_prefix)


#: name -> (M/M0, V/V0, eta [N s/m])
CONDITIONS = {
    "nominal": _cell("undamped", "nominal"),
    "worst_undamped": _cell("undamped", "worst"),
    "damped_best": _cell("damped", "best (Fig. 5b)"),
}


def condition(name):
    """(M [kg], V [m/s], eta [N s/m], the chain's parameters) of the condition ``name``."""
    mr, vr, eta = CONDITIONS[name]
    p = UNDAMPED.with_(eta_Ns_per_m=eta)
    return mr * p.M0_kg, vr * p.V0_m_per_s, eta, p
