"""One candidate's objective: its robust measure over the problem's impacts, every impact's
value certified.

For each impact (M/M0, V/V0) of problem.scales the bistable chain of candidate x runs through
problem.backend (backends.point with the bistable material alone) and its value

    f = ke_mid_fraction = max_t KE_{N/2} / (M V^2 / 2)

climbs the problem's tolerance ladder until two successive rungs agree to problem.target
(certify.local_distribution, the rule ``point --uncertainty`` applies to each of its samples);
the objective is robust_measure(f_1..f_n, problem.measure). Every f is then within about
``target`` (relative) of its converged value, so the objective is too: a mean, percentile or
tail mean of values each within a relative error e is within e itself.

``evaluate`` never raises: a candidate whose runs fail has objective inf (the search ranks it
last) and its error recorded.
"""
from __future__ import annotations

import math
import time

from ..backends import BISTABLE_ONLY, point
from ..certify import local_distribution
from .measures import robust_measure
from .problem import DesignProblem

METRIC = "ke_mid_fraction"


def sample_values(problem: DesignProblem, x, backend: str | None = None, scales=None,
                  target: float | None = None) -> dict:
    """The certified values of candidate x over problem.scales (or the given ``scales``):
    local_distribution's dict (values, n_converged, max_convergence, ...) and n_runs."""
    eta, settings = problem.eta_and_chain_settings(x)
    runs = [0]

    def run(mass_ratio: float, velocity_ratio: float, rtol: float) -> dict:
        runs[0] += 1
        return point(mass_ratio, velocity_ratio, eta=eta, backend=backend or problem.backend,
                     rtol=rtol, reading=problem.reading, settings=settings,
                     materials=BISTABLE_ONLY)

    loc = local_distribution(run, None, rtols=problem.rtols,
                             target=problem.target if target is None else target, key=METRIC,
                             scales=problem.scales if scales is None else scales)
    return dict(loc, n_runs=runs[0])


def evaluate(problem: DesignProblem, x) -> dict:
    """Candidate x's record: x, its settings, objective, values, n_converged, max_convergence,
    n_runs, wall_s, status ("ok" or "failed") and error."""
    start = time.perf_counter()
    record = {"x": [float(v) for v in x], "settings": problem.settings_of(x),
              "objective": math.inf, "values": [], "n_converged": 0,
              "max_convergence": math.nan, "n_runs": 0, "status": "failed", "error": ""}
    try:
        loc = sample_values(problem, x)
        objective = robust_measure(loc["values"], problem.measure)
        record.update(values=loc["values"], n_converged=loc["n_converged"],
                      max_convergence=loc["max_convergence"], n_runs=loc["n_runs"],
                      objective=objective if math.isfinite(objective) else math.inf,
                      status="ok" if math.isfinite(objective) else "failed",
                      error="" if math.isfinite(objective) else "a value is not finite")
    except Exception as exc:  # a candidate that cannot run is recorded; the search goes on
        record["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
    record["wall_s"] = time.perf_counter() - start
    return record


class Objective:
    """evaluate(problem, x) as a picklable callable of x alone (what a worker process runs)."""

    def __init__(self, problem: DesignProblem):
        self.problem = problem

    def __call__(self, x) -> dict:
        return evaluate(self.problem, x)
