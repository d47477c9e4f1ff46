"""The verification of a search: the best design and the paper's material again, on impacts the
search never saw, through two solvers, with the objective's uncertainty.

For a box distribution (c_M, c_V, +-U; problem.distribution "box") each material runs
``point --uncertainty U --samples S --metric ke_mid_fraction --set ...`` (harness.point's
certified_point: its own sample of the same distribution, drawn from the cell's seed, not the
search's), three times:

core       S samples, each certified to the search's target: the measure, its bootstrap error
tight      the same samples certified to target / 100: how far the tolerance moves the measure
reference  the first S_ref of those samples (numpy draws them in order: the same impacts)
           through the SciPy reference (backends "reference"): its measure against the core's
           measure of the same S_ref impacts, and the largest difference of one impact

For an explicit sample of impacts (--impacts FILE) the same three runs use that sample
(objective.sample_values): nothing out of the sample exists to check it on.

The verdict: the paper's measure minus the best's, d, with its paired bootstrap error s (both
on the same impacts, resampled together) and the tolerance's share t (the two tight-vs-core
changes added): the best beats the paper where d > 2 s + t.
"""
from __future__ import annotations

import math

from .measures import bootstrap, paired_bootstrap, robust_measure
from .objective import METRIC, sample_values
from .problem import DesignProblem

#: The tight run's target: the search's divided by this.
TIGHTEN = 100.0
#: The verdict's width: the difference must exceed this many paired bootstrap errors (plus t).
SIGMAS = 2.0


def point_command(problem: DesignProblem, x, samples: int, backend: str = "core") -> list[str]:
    """The ``python -m harness point`` arguments of one verification run (box distributions)."""
    d = problem.distribution
    eta, settings = problem.eta_and_chain_settings(x)
    argv = ["point", "--backend", backend, "--mass-ratio", repr(d["mass_ratio"]),
            "--velocity-ratio", repr(d["velocity_ratio"]), "--eta", repr(eta),
            "--uncertainty", repr(d["spread"]), "--samples", str(samples), "--metric", METRIC,
            "--target", repr(problem.target)]
    for name, value in settings.items():
        argv += ["--set", f"{name}={value!r}"]
    return argv


def _task(args) -> dict:
    """One verification run (a worker process runs it): its sample values, in order."""
    problem, x, backend, samples, target = args
    if problem.distribution.get("kind") == "box":
        from ..point import certified_point
        d = problem.distribution
        eta, settings = problem.eta_and_chain_settings(x)
        res = certified_point(d["mass_ratio"], d["velocity_ratio"], eta=eta, backend=backend,
                              reading=problem.reading, target=target, uncertainty=d["spread"],
                              samples=samples, settings=settings, metric=METRIC)
        loc = res["local"]
        return {"values": loc["values"], "n_converged": loc["n_converged"],
                "centre": res["ke_mid_fraction"]}
    loc = sample_values(problem, x, backend=backend, scales=problem.scales[:samples],
                        target=target)
    return {"values": loc["values"], "n_converged": loc["n_converged"]}


def verify_designs(problem: DesignProblem, designs: dict, samples: int, reference_samples: int,
                   mapper) -> dict:
    """Verify {name: x} (the best and the paper's): per design its measures and commands, and
    the verdict of the first against the second (module docstring)."""
    if problem.distribution.get("kind") != "box":
        samples = reference_samples = min(samples, len(problem.scales))
    if not (2 <= reference_samples <= samples):
        raise ValueError(f"reference samples = {reference_samples!r} is invalid: give 2 .. "
                         f"{samples} (the verification's samples)")
    tight = problem.target / TIGHTEN
    runs = [(name, kind, (problem, x, backend, n, target)) for name, x in designs.items()
            for kind, backend, n, target in (("core", "core", samples, problem.target),
                                             ("tight", "core", samples, tight),
                                             ("reference", "reference", reference_samples,
                                              problem.target))]
    results = mapper.map(_task, [args for _, _, args in runs])
    by = {(name, kind): res for (name, kind, _), res in zip(runs, results)}
    out = {"samples": samples, "reference_samples": reference_samples,
           "target": problem.target, "tight_target": tight, "measure": problem.measure,
           "designs": {}}
    for name, x in designs.items():
        core, tig, ref = by[name, "core"]["values"], by[name, "tight"]["values"], \
            by[name, "reference"]["values"]
        m_core, m_tight = robust_measure(core, problem.measure), robust_measure(tig, problem.measure)
        m_ref_core = robust_measure(core[:reference_samples], problem.measure)
        m_ref = robust_measure(ref, problem.measure)
        per_impact = [abs(r / c - 1.0) for r, c in zip(ref, core[:reference_samples])]
        entry = {
            "settings": problem.settings_of(x), "values": core,
            "measure": m_core, "bootstrap_se": bootstrap(core, problem.measure),
            "n_converged": by[name, "core"]["n_converged"],
            "tight_measure": m_tight, "tolerance_change": abs(m_tight - m_core),
            "reference_measure": m_ref, "core_measure_same_impacts": m_ref_core,
            "reference_relative_difference": abs(m_ref / m_ref_core - 1.0),
            "reference_max_impact_difference": max(per_impact),
            "reference_agrees_1e-3": bool(abs(m_ref / m_ref_core - 1.0) <= 1e-3),
            "reference_values": ref,
        }
        if problem.distribution.get("kind") == "box":
            entry["commands"] = {
                "core": "python -m harness " + " ".join(point_command(problem, x, samples)),
                "reference": "python -m harness " + " ".join(
                    point_command(problem, x, reference_samples, "reference"))}
        out["designs"][name] = entry
    names = list(designs)
    if len(names) == 2:
        best, paper = (out["designs"][n] for n in names)
        pair = paired_bootstrap(paper["values"], best["values"], problem.measure)
        t = best["tolerance_change"] + paper["tolerance_change"]
        margin = pair["difference"] - (SIGMAS * pair["se"] + t)
        out["verdict"] = {
            "difference": pair["difference"], "paired_bootstrap_se": pair["se"],
            "share_of_resamples_not_better": pair["share_not_positive"],
            "tolerance_uncertainty": t, "uncertainty": SIGMAS * pair["se"] + t,
            "relative_improvement": pair["difference"] / paper["measure"],
            "beats": bool(margin > 0 and math.isfinite(margin)),
            "rule": f"difference > {SIGMAS:g} x paired bootstrap SE + tolerance change",
            "reference_confirms": bool(best["reference_agrees_1e-3"]
                                       and paper["reference_agrees_1e-3"]
                                       and robust_measure(best["reference_values"], problem.measure)
                                       < robust_measure(paper["reference_values"], problem.measure)),
        }
    return out

