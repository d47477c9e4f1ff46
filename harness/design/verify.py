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
tail       the impacts the measure rests on (cvar<q>: its k worst; tail_indices) through the
           reference, one by one: the measure with their reference values in place of the
           core's against the core's own (a small subset alone would rarely hold the tail)

For an explicit sample of impacts (--impacts FILE) the same three runs use that sample
(objective.sample_values): nothing out of the sample exists to check it on.

The verdict: the paper's measure minus the best's, d, with its paired bootstrap error s (both
on the same impacts, resampled together) and the tolerance's share t (the two tight-vs-core
changes added): the best beats the paper where d > 2 s + t; the reference confirms it where
both materials' measures agree with it to 1e-3 (subset and tail) and its tail values still give
d > 2 s + t.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..certify import sample_seed, uniform_scales
from .measures import bootstrap, paired_bootstrap, parse_measure, robust_measure
from .objective import METRIC, sample_values
from .problem import DesignProblem

#: The tight run's target: the search's divided by this.
TIGHTEN = 100.0
#: Reported beside the search's own measure, on the same impacts (how fragile each is).
OTHER_MEASURES = ("mean", "p90", "cvar90", "max")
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
    """One verification run (a worker process runs it): its sample values, in order.
    ``scales`` given: those impacts alone (objective.sample_values); else the verification's
    own sample (point --uncertainty for a box distribution)."""
    problem, x, backend, samples, target, scales = args
    if scales is None and problem.distribution.get("kind") == "box":
        from ..point import certified_point
        d = problem.distribution
        eta, settings = problem.eta_and_chain_settings(x)
        res = certified_point(d["mass_ratio"], d["velocity_ratio"], eta=eta, backend=backend,
                              reading=problem.reading, target=target, uncertainty=d["spread"],
                              samples=samples, settings=settings, metric=METRIC)
        loc = res["local"]
        return {"values": loc["values"], "n_converged": loc["n_converged"]}
    if backend == "reference":  # solve_ivp honours no rtol below MIN_RTOL
        from ..backends import RTOL_FLOORS
        problem = dataclasses.replace(problem, rtols=tuple(
            r for r in problem.rtols if r >= RTOL_FLOORS["reference"]))
    loc = sample_values(problem, x, backend=backend,
                        scales=problem.scales[:samples] if scales is None else scales,
                        target=target)
    return {"values": loc["values"], "n_converged": loc["n_converged"]}


def peak_contact_force(problem: DesignProblem, x) -> dict:
    """The Hertz contact force's continuous-time maximum [N] at the distribution's centre (or
    its first impact), the bistable chain of x at rtol 1e-12 (the core's ContactPeak, what the
    FMU's contact_force_max reports): what the impactor feels, for the report."""
    from bistable_absorber.contact_peak import ContactPeak
    from bistable_absorber.simulation import ChainSimulation
    d = problem.distribution
    mr, vr = ((d["mass_ratio"], d["velocity_ratio"]) if d.get("kind") == "box"
              else tuple(problem.scales[0]))
    eta, _ = problem.eta_and_chain_settings(x)
    base, chain = problem.chain_for_eta(eta), problem.chain_of(x)
    sim = ChainSimulation(chain, "bistable", mr * base.M0_kg, vr * base.V0_m_per_s, rtol=1e-12,
                          track="none")
    peak = ContactPeak()
    sim.advance_to(sim.t_stop, on_step=peak)
    return {"mass_ratio": mr, "velocity_ratio": vr, "contact_force_max_N": peak.value,
            "t_s": peak.time}


def _contact_task(args) -> dict:
    problem, x = args
    return peak_contact_force(problem, x)


def verification_impacts(problem: DesignProblem, x, samples: int) -> list:
    """The impacts (M/M0, V/V0) the verification's core run draws, in order: point
    --uncertainty's (certify.uniform_scales from the cell's sample_seed, scaled by the
    centre), or the problem's own for an explicit sample."""
    d = problem.distribution
    if d.get("kind") != "box":
        return [tuple(s) for s in problem.scales[:samples]]
    eta, _ = problem.eta_and_chain_settings(x)
    scales = uniform_scales(d["spread"], samples,
                            sample_seed(d["mass_ratio"], d["velocity_ratio"], eta))
    return [(d["mass_ratio"] * float(a), d["velocity_ratio"] * float(b)) for a, b in scales]


def tail_indices(values, measure: str) -> list:
    """The impacts a tail measure rests on: the k largest values, k = the cvar's count (for
    mean and max: the largest tenth and the largest one, for p<q>: the values above the
    (q - 5)-th percentile)."""
    kind, q = parse_measure(measure)
    n = len(values)
    if kind == "max":
        k = 1
    elif kind == "mean":
        k = math.ceil(0.1 * n)
    else:
        k = math.ceil((1.0 - max(q - (5.0 if kind == "p" else 0.0), 0.0) / 100.0) * n - 1e-9)
    return [int(i) for i in np.argsort(values)[::-1][:max(1, k)]]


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
    runs = [(name, kind, (problem, x, backend, n, target, None)) for name, x in designs.items()
            for kind, backend, n, target in (("core", "core", samples, problem.target),
                                             ("tight", "core", samples, tight),
                                             ("reference", "reference", reference_samples,
                                              problem.target))]
    results = mapper.map(_task, [args for _, _, args in runs])
    by = {(name, kind): res for (name, kind, _), res in zip(runs, results)}
    # the reference again on the impacts the measure rests on, one task each
    tails = {name: tail_indices(by[name, "core"]["values"], problem.measure) for name in designs}
    impacts = {name: verification_impacts(problem, x, samples) for name, x in designs.items()}
    tail_runs = [(name, i) for name in designs for i in tails[name]]
    tail_values = mapper.map(_task, [(problem, designs[name], "reference", 1, problem.target,
                                      [impacts[name][i]]) for name, i in tail_runs])
    tail_of = {key: res["values"][0] for key, res in zip(tail_runs, tail_values)}
    contact = dict(zip(designs, mapper.map(_contact_task,
                                           [(problem, x) for x in designs.values()])))
    out = {"samples": samples, "reference_samples": reference_samples,
           "target": problem.target, "tight_target": tight, "measure": problem.measure,
           "designs": {}}
    for name, x in designs.items():
        out["designs"][name] = _design_entry(problem, x, name, by, tails[name], tail_of, samples,
                                             reference_samples, impacts[name])
        out["designs"][name]["contact"] = contact[name]
    names = list(designs)
    if len(names) == 2:
        out["verdict"] = _verdict(problem, *(out["designs"][n] for n in names))
    return out


def _design_entry(problem, x, name, by, tail, tail_of, samples, reference_samples,
                  impacts) -> dict:
    core, tig = by[name, "core"]["values"], by[name, "tight"]["values"]
    ref = by[name, "reference"]["values"]
    m_core, m_tight = robust_measure(core, problem.measure), robust_measure(tig, problem.measure)
    m_ref_core = robust_measure(core[:reference_samples], problem.measure)
    m_ref = robust_measure(ref, problem.measure)
    substituted = list(core)
    for i in tail:
        substituted[i] = tail_of[name, i]
    m_sub = robust_measure(substituted, problem.measure)
    per_impact = [abs(r / c - 1.0) for r, c in zip(ref, core[:reference_samples])]
    per_tail = [abs(tail_of[name, i] / core[i] - 1.0) for i in tail]
    entry = {
        "settings": problem.settings_of(x), "values": core,
        "measure": m_core, "bootstrap_se": bootstrap(core, problem.measure),
        "n_converged": by[name, "core"]["n_converged"],
        "tight_measure": m_tight, "tolerance_change": abs(m_tight - m_core),
        "reference_measure": m_ref, "core_measure_same_impacts": m_ref_core,
        "reference_relative_difference": abs(m_ref / m_ref_core - 1.0),
        "reference_max_impact_difference": max(per_impact),
        "reference_values": ref,
        "tail_impacts": [list(impacts[i]) for i in tail],
        "tail_reference_values": [tail_of[name, i] for i in tail],
        "tail_core_values": [core[i] for i in tail],
        "tail_max_impact_difference": max(per_tail),
        "reference_tail_measure": m_sub,
        "reference_tail_relative_difference": abs(m_sub / m_core - 1.0),
    }
    entry["other_measures"] = {m: {"value": robust_measure(core, m),
                                   "bootstrap_se": bootstrap(core, m)} for m in OTHER_MEASURES}
    entry["reference_agrees_1e-3"] = bool(entry["reference_relative_difference"] <= 1e-3
                                          and entry["reference_tail_relative_difference"] <= 1e-3)
    if problem.distribution.get("kind") == "box":
        entry["commands"] = {
            "core": "python -m harness " + " ".join(point_command(problem, x, samples)),
            "reference": "python -m harness " + " ".join(
                point_command(problem, x, reference_samples, "reference"))}
    return entry


def _verdict(problem, best: dict, paper: dict) -> dict:
    pair = paired_bootstrap(paper["values"], best["values"], problem.measure)
    t = best["tolerance_change"] + paper["tolerance_change"]
    margin = pair["difference"] - (SIGMAS * pair["se"] + t)
    return {
        "difference": pair["difference"], "paired_bootstrap_se": pair["se"],
        "share_of_resamples_not_better": pair["share_not_positive"],
        "tolerance_uncertainty": t, "uncertainty": SIGMAS * pair["se"] + t,
        "relative_improvement": pair["difference"] / paper["measure"],
        "beats": bool(margin > 0 and math.isfinite(margin)),
        "rule": f"difference > {SIGMAS:g} x paired bootstrap SE + tolerance change",
        # the reference reproduces both measures (the tail they rest on and a point
        # --uncertainty subset) to 1e-3, and with its tail values the best still beats
        "reference_confirms": bool(
            best["reference_agrees_1e-3"] and paper["reference_agrees_1e-3"]
            and paper["reference_tail_measure"] - best["reference_tail_measure"]
            > SIGMAS * pair["se"] + t),
    }
