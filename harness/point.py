"""One impact condition, both materials: the KE ratio, certified.

    python -m harness point --mass-ratio 1 --velocity-ratio 1 [--eta 0.164] [--json]
    python -m harness point --uncertainty 0.01 --samples 32 --json
    python -m harness point --metric ke_mid_fraction --uncertainty 0.2 --set b2=1.25e7

--metric says which value is certified and distributed: ke_ratio (default, the paper's: both
materials) or ke_mid_fraction = max_t KE_{N/2} / (M V^2 / 2) of the bistable chain alone, the
share of the impactor's kinetic energy that reaches the middle layer (what ``design``
minimises; the linear control is not run).

By default the value checks itself (harness/certify.py): the tolerance climbs from --rtol a
decade at a time until two successive values agree to --target (or the backend's tightest
tolerance is reached), and two physically identical impacts (V scaled by 1 +- 1e-9) say whether
the cell is sensitive; a sensitive or unconverged result prints a one-line warning. The JSON
adds to the pair's keys: convergence, converged, rtol_used, verdict, robustness, evidence,
warning, and with --uncertainty: local = {uncertainty, n, median, p10, p90, min, max,
n_converged, values (every sample's value, in the order drawn)}. --no-check runs the pair once at
--rtol.

--backend ode45 is MATLAB's ode45 (harness/reference/ode45.py), and its value is ode45's at
the tolerance given: by default MATLAB's own, rtol 1e-3 and atol 1e-6, what the paper's authors
ran. It is checked, not climbed: the same impact one decade tighter is reported beside it
(check_rtol, check_ke_ratio; convergence is the difference of the two), never instead of it.

A timing knob: --repeat K runs the pair K more times at the tolerance used, after everything
else; the JSON then has first_wall_s (the first run of the pair, at --rtol: it includes
loading the compiled code), wall_s (the best of the K warm runs: the pair itself, without
point's own checks), warm_walls_s (all K), repeat (K) and total_wall_s (the whole command;
without --repeat that is wall_s).

    python -m harness point --no-check --repeat 5 --json
"""
from __future__ import annotations

import argparse
import json
import math
import time

from .certify import (DEFAULT_ENSEMBLE_STEP, DEFAULT_SAMPLES, DEFAULT_TARGET, certify,
                      local_distribution, sample_seed)
from .fmu.build import default_fmu_path, display_path

#: The ensemble point uses to detect a sensitive cell: V * (1 + k 1e-9), k = -1, 1.
POINT_ENSEMBLE = 1
#: The values point can certify (--metric): the paper's KE ratio, or the bistable chain's
#: ke_mid_fraction (backends.point).
METRICS = ("ke_ratio", "ke_mid_fraction")


def ladder_from(rtol: float, floor: float, rungs: int | None = None) -> tuple:
    """rtol, rtol/10, ... down to floor (inclusive, within round-off); at most `rungs`."""
    out = [float(rtol)]
    while out[-1] / 10 >= floor * (1 - 1e-9) and (rungs is None or len(out) < rungs):
        out.append(out[-1] / 10)
    return tuple(out)


def certified_point(mass_ratio: float, velocity_ratio: float, eta: float = 0.0,
                    backend: str | None = None, rtol: float | None = None, fmu_path=None,
                    reading: str | None = None, check: bool = True,
                    target: float = DEFAULT_TARGET, uncertainty: float | None = None,
                    samples: int = DEFAULT_SAMPLES, repeat: int = 0,
                    settings: dict | None = None, metric: str = "ke_ratio") -> dict:
    """backends.point plus its certificate (and local distribution) of ``metric`` (METRICS):
    the keys above."""
    from . import backends
    backend = backend or backends.DEFAULT_BACKEND
    if metric not in METRICS:
        raise ValueError(f"metric = {metric!r} is invalid: use one of {', '.join(METRICS)}")
    materials = backends.BISTABLE_ONLY if metric == "ke_mid_fraction" else backends.BOTH_MATERIALS
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 0:
        raise ValueError(f"repeat = {repeat!r} is invalid: give a whole number of warm runs "
                         ">= 0 (0: none)")
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ValueError(f"target = {target!r} is invalid: give a relative difference > 0, "
                         "e.g. 1e-3")
    start = time.perf_counter()
    kw = dict(eta=eta, backend=backend, fmu_path=fmu_path, reading=reading, settings=settings,
              materials=materials)

    def run(m_scale: float, v_scale: float, r: float) -> dict:
        return backends.point(mass_ratio * m_scale, velocity_ratio * v_scale, rtol=r, **kw)

    first = backends.point(mass_ratio, velocity_ratio, rtol=rtol, **kw)
    rtol = first["rtol"]
    if not check:
        res = dict(first, convergence=None, converged=None, rtol_used=rtol, verdict="unchecked",
                   robustness=None, evidence="", warning="")
    else:
        floor = backends.RTOL_FLOORS[backend]
        # ode45 is checked, not climbed: its point is MATLAB's result at the given tolerance
        rtols = ladder_from(rtol, floor, rungs=2 if backend == "ode45" else None)
        cache = {(1.0, 1.0, rtol): first}

        def cached(m_scale, v_scale, r):
            key = (m_scale, v_scale, r)
            if key not in cache:
                cache[key] = run(m_scale, v_scale, r)
            return cache[key]
        cert = certify(cached, rtols, target, POINT_ENSEMBLE, DEFAULT_ENSEMBLE_STEP, key=metric)
        lad = cert.ladder
        # ode45 reports its value at the given tolerance (MATLAB's by default) and the tighter
        # rung as its check; every other backend reports the rung its ladder ended on
        k = 0 if backend == "ode45" else -1
        res = dict(lad.results[k], convergence=lad.convergence, converged=lad.converged,
                   rtol_used=lad.rtols[k], rtol=lad.rtols[k], verdict=cert.verdict,
                   robustness=cert.robustness, evidence=cert.evidence,
                   warning=_warning(cert, backend, metric))
        if backend == "ode45" and len(lad.rtols) > 1:
            res.update(check_rtol=lad.rtols[-1], check_ke_ratio=lad.results[-1]["ke_ratio"])
        rtol = lad.rtols[k]
    if uncertainty is not None:
        rtols = (ladder_from(rtol * 10, backends.RTOL_FLOORS[backend])
                 if backend != "ode45" else (rtol,))
        loc = local_distribution(run, uncertainty, samples, rtols, target,
                                 seed=sample_seed(mass_ratio, velocity_ratio, eta), key=metric)
        res["local"] = {k: loc[k] for k in ("uncertainty", "n", "median", "p10", "p90", "min",
                                            "max", "n_converged", "values")}
    res["metric"] = metric
    res["wall_s"] = time.perf_counter() - start
    if repeat:
        warm = [run(1.0, 1.0, res["rtol_used"])["wall_s"] for _ in range(repeat)]
        res.update(repeat=repeat, first_wall_s=first["wall_s"], warm_walls_s=warm,
                   wall_s=min(warm), total_wall_s=time.perf_counter() - start)
    return res


def _warning(cert, backend: str, metric: str = "ke_ratio") -> str:
    if cert.verdict == "converged":
        return ""
    if cert.verdict in ("sensitive", "chaotic"):
        return (f"warning: sensitive cell: V * (1 +- {DEFAULT_ENSEMBLE_STEP:g}) moves "
                f"{'the KE ratio' if metric == 'ke_ratio' else metric} "
                f"by {cert.robustness:.2g}; a single value here is one sample: use "
                f"--uncertainty 0.01 for its distribution ({cert.verdict})")
    if backend == "ode45":
        return (f"warning: not converged: 10x tighter moves the KE ratio by "
                f"{cert.ladder.convergence:.2g} (ode45 at MATLAB's tolerance)")
    return f"warning: {cert.evidence}"


def _finite_or_none(obj):
    """JSON has no NaN or inf: not-measured numbers become null."""
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _fmt(x, spec=".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def parse_settings(specs) -> dict:
    """["b2=1.3e7", "N=50", ...] (``--set``) as {name: number}; ValueError naming a bad one."""
    out = {}
    for spec in specs or ():
        name, sep, value = spec.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = None
        if not sep or not name or number is None:
            raise ValueError(f"--set {spec!r} is invalid: give NAME=NUMBER, e.g. --set b2=1.3e7")
        out[name.strip()] = int(number) if name.strip() == "N" and number.is_integer() else number
    return out


def _cmd_point(args) -> int:
    res = certified_point(args.mass_ratio, args.velocity_ratio, eta=args.eta,
                          backend=args.backend, rtol=args.rtol, fmu_path=args.fmu,
                          reading=args.reading, check=not args.no_check, target=args.target,
                          uncertainty=args.uncertainty, samples=args.samples,
                          repeat=args.repeat, settings=parse_settings(args.set),
                          metric=args.metric)
    if args.json:
        print(json.dumps(_finite_or_none(res)))
        return 0
    lines = [
        f"M/M0 = {res['mass_ratio']:g}, V/V0 = {res['velocity_ratio']:g}  "
        f"(M = {res['M']:.6g} kg, V = {res['V']:.6g} m/s, eta = {res['eta']:g} N s/m)",
        f"  max KE at layer N/2: bistable {res['ke_mid_max_bistable']:.6e} J, "
        f"linear {_fmt(res['ke_mid_max_linear'], '.6e')} J",
        f"  KE ratio (linear / bistable) = {_fmt(res['ke_ratio'], '.6g')}"
        if res["metric"] == "ke_ratio" else
        f"  ke_mid_fraction (max KE at layer N/2 / impactor KE, bistable) = "
        f"{res['ke_mid_fraction']:.6g}",
        f"  backend {res['backend']}, rtol {res['rtol_used']:g}, convergence "
        f"{_fmt(res['convergence'], '.2g')} ({res['verdict']}), ensemble spread "
        f"{_fmt(res['robustness'], '.2g')}, energy-balance error {res['energy_error']:.2e}, "
        f"wall {res.get('total_wall_s', res['wall_s']):.3f} s"]
    if res.get("settings"):
        lines.insert(1, "  chain: " + ", ".join(f"{k} = {v:g}" for k, v in res["settings"].items())
                     + " (the rest the paper's)")
    if "local" in res:
        loc = res["local"]
        lines.append(f"  {res['metric']} over M, V * (1 +- {loc['uncertainty']:g}), {loc['n']} "
                     "samples: median "
                     f"{loc['median']:.4g}, p10 {loc['p10']:.4g}, p90 {loc['p90']:.4g}, min "
                     f"{loc['min']:.4g}, max {loc['max']:.4g}")
    if "check_rtol" in res:
        lines.append(f"  check: rtol {res['check_rtol']:g} (10x tighter) gives KE ratio "
                     f"{res['check_ke_ratio']:.6g}; the value above is ode45 at rtol "
                     f"{res['rtol_used']:g}")
    if res.get("repeat"):
        lines.append(f"  timing: first run {res['first_wall_s']:.4f} s, best of {res['repeat']} "
                     f"warm runs {res['wall_s']:.4f} s (the pair at rtol {res['rtol_used']:g}; "
                     f"command {res['total_wall_s']:.3f} s)")
    if res.get("warning"):
        lines.append(res["warning"])
    print("\n".join(lines))
    return 0


def register(subparsers) -> None:
    from bistable_absorber import DEFAULT_READING, READINGS

    from .backends import BACKENDS, DEFAULT_BACKEND
    p = subparsers.add_parser(
        "point", help="one impact condition, both materials: the KE ratio, with its convergence",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mass-ratio", type=float, default=1.0, help="M / M0 (default 1)")
    p.add_argument("--velocity-ratio", type=float, default=1.0, help="V / V0 (default 1)")
    p.add_argument("--eta", type=float, default=0.0,
                   help="intersite damping [N s/m] (default 0; the paper's damped chain: 0.164)")
    p.add_argument("--backend", choices=BACKENDS, default=DEFAULT_BACKEND,
                   help=f"default {DEFAULT_BACKEND}: the compiled core; fmu: the FMU through "
                        "fmpy; reference: SciPy solve_ivp; ode45: MATLAB's ode45 algorithm")
    p.add_argument("--rtol", type=float, default=None,
                   help="relative tolerance to start from (default: the backend's: 1e-12; "
                        "ode45: 1e-3)")
    p.add_argument("--reading", choices=sorted(READINGS), default=DEFAULT_READING,
                   help=f"the paper's parameter reading (default {DEFAULT_READING})")
    p.add_argument("--target", type=float, default=DEFAULT_TARGET,
                   help="convergence target: successive tolerances agree to this (default 1e-3)")
    p.add_argument("--no-check", action="store_true",
                   help="run once at --rtol: no convergence or sensitivity check")
    p.add_argument("--uncertainty", type=float, default=None, metavar="U",
                   help="also sample M and V within +-U (relative, e.g. 0.01) and report the "
                        "distribution")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                   help=f"samples for --uncertainty (default {DEFAULT_SAMPLES})")
    p.add_argument("--fmu", default=None,
                   help="FMU for --backend fmu (default "
                        f"{display_path(default_fmu_path('default'))}, built if missing)")
    p.add_argument("--repeat", type=int, default=0, metavar="K",
                   help="then run the pair K more times at the tolerance used and report "
                        "first_wall_s and wall_s = the best warm run (default 0)")
    p.add_argument("--set", action="append", default=None, metavar="NAME=VALUE",
                   help="a chain parameter other than the paper's, by its FMU name: N, b1, b2, "
                        "b3, k_lin, m, K_c, a (repeat; e.g. --set b2=1.3e7 --set N=50). M0 and "
                        "V0 stay the paper's: the same impact in kg and m/s")
    p.add_argument("--metric", choices=METRICS, default="ke_ratio",
                   help="the value certified and distributed: ke_ratio (default; both "
                        "materials) or ke_mid_fraction = max KE at layer N/2 / impactor KE of "
                        "the bistable chain alone (what `design` minimises)")
    p.add_argument("--json", action="store_true", help="print one JSON line")
    p.set_defaults(func=_cmd_point)
