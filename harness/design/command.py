"""The robust design search (docs/design.md):

    python -m harness design --param b1=1.5e4:3.5e4 --param b2=1e7:2.5e7 --param b3=1e9:4e9 \\
        --mass-ratio 1 --velocity-ratio 1 --spread 0.2 --samples 32 --measure cvar90 \\
        --max-snap-force 12.65 --max-strain 0.45 --seed 1 --out out/design

finds the chain parameters (--param NAME=LO:HI, any of eta, N, b1, b2, b3, k_lin, m, K_c) that
minimise a robust measure (--measure: mean, max, p<q>, cvar<q>) of

    f = max_t KE_{N/2} / (M V^2 / 2)      (the bistable chain; the share of the impactor's
                                           kinetic energy that reaches the middle layer)

over the impacts M/M0 = c_M (1 + U a), V/V0 = c_V (1 + U b), a, b uniform in [-1, 1]
(--mass-ratio, --velocity-ratio, --spread U, --samples; or --impacts FILE.csv), every f
certified (its tolerance ladder, --rtols, climbed until two rungs agree to --target), under the
constraints: the law stays bistable; --max-snap-force F (the force a layer transmits before it
snaps); --max-strain E (|eps2|, the second stable point within the cell's stroke);
--total-mass and --total-length fixed (X: m or a = X / N) or bounded (LO:HI). Other parameters
stay the paper's or --set NAME=VALUE.

The search is scipy's differential_evolution, seeded (--seed), --popsize times the number of
parameters candidates a generation for --generations generations, each generation's candidates
in parallel (--jobs worker processes, or --scheduler on a Dask cluster). Then the best and the
paper's material are verified on impacts the search never saw, through the core and the SciPy
reference (``point --uncertainty``; --verify-samples, --reference-samples), and their KE-ratio
maps drawn (--map-grid). Written to --out: best.json, history.csv/json, verification.json,
objective.png, maps/, summary.txt (harness/design/report.py).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..io_checks import ensure_writable_dir
from .measures import MEASURE_HELP
from .problem import DESIGNABLE, DesignProblem, box_scales, read_impacts

#: The maps' grids: the impact box (BOX_CELLS x BOX_CELLS, linear in M and V over the search's
#: distribution, c (1 - U) .. c (1 + U)), the paper's 8 x 8 and 15 x 15, or none.
MAP_GRIDS = ("box", "quarter", "paper", "none")
BOX_CELLS = 9


def _range(option: str, text: str) -> tuple:
    """"LO:HI" -> (LO, HI); "X" -> (X, X) where fixed values are allowed."""
    parts = text.split(":")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) not in (1, 2):
        raise ValueError(f"{option} {text!r} is invalid: give a number X or a range LO:HI")
    return values * 2 if len(values) == 1 else values


def _param(spec: str) -> tuple:
    name, sep, text = spec.partition("=")
    rng = _range(f"--param {name}", text) if sep else ()
    if not sep or len(rng) != 2 or rng[0] == rng[1]:
        raise ValueError(f"--param {spec!r} is invalid: give NAME=LO:HI with NAME one of "
                         f"{', '.join(DESIGNABLE)}, e.g. --param b2=1e7:2.5e7")
    return name.strip(), rng


def build_problem(args) -> DesignProblem:
    from ..point import parse_settings
    params = [_param(s) for s in args.param or ()]
    fixed = parse_settings(args.set)
    if args.impacts:
        scales = read_impacts(args.impacts)
        distribution = {"kind": "samples", "file": str(args.impacts)}
    else:
        scales = box_scales(args.mass_ratio, args.velocity_ratio, args.spread, args.samples,
                            args.seed)
        distribution = {"kind": "box", "mass_ratio": args.mass_ratio,
                        "velocity_ratio": args.velocity_ratio, "spread": args.spread,
                        "samples": args.samples, "seed": args.seed}
    return DesignProblem(
        parameters=tuple(n for n, _ in params), bounds=tuple(b for _, b in params),
        scales=scales, measure=args.measure, fixed=tuple(fixed.items()),
        max_snap_force=args.max_snap_force, max_strain=args.max_strain,
        total_mass=_range("--total-mass", args.total_mass) if args.total_mass else None,
        total_length=_range("--total-length", args.total_length) if args.total_length else None,
        backend=args.backend, rtols=tuple(args.rtols), target=args.target,
        reading=args.reading, distribution=distribution)


def _mapper(args):
    from .search import DaskMap, LocalMap
    if args.scheduler is not None and args.jobs is not None:
        raise ValueError("--jobs and --scheduler are both given: give one")
    return DaskMap(args.scheduler) if args.scheduler else LocalMap(args.jobs)


def _map_axes(problem: DesignProblem, grid: str) -> tuple:
    """(log10 M/M0 values, log10 V/V0 values) of the maps' grid."""
    from ..sweep import GRIDS
    if grid != "box":
        return GRIDS[grid], GRIDS[grid]
    d = problem.distribution
    if d.get("kind") != "box":
        raise ValueError("--map-grid box needs a box distribution (--spread): give --map-grid "
                         "quarter, paper or none with --impacts")
    return tuple(tuple(math.log10(c * (1.0 + d["spread"] * t))
                       for t in np.linspace(-1.0, 1.0, BOX_CELLS))
                 for c in (d["mass_ratio"], d["velocity_ratio"]))


def _maps(out: Path, problem: DesignProblem, designs: dict, grid: str, jobs,
          progress: bool) -> dict:
    """The KE-ratio maps of {name: x} (the best material and the paper's): one sweep each
    (harness.sweep, the core, the default ladder and ensemble) over the named grid, with the
    candidate's settings as one-valued axes (so that every row reruns with point --set)."""
    from ..sweep import CellConfig, LocalPool, run_sweep
    m_exp, v_exp = _map_axes(problem, grid)
    folders = {name: out / "maps" / name for name in designs}
    with LocalPool(jobs) as pool:
        for name, x in designs.items():
            eta, settings = problem.eta_and_chain_settings(x)
            config = CellConfig(backend="core", eta=eta, axes=tuple(settings),
                                reading=problem.reading or "exact-roots")
            run_sweep(folders[name], config, m_exp, v_exp, executor=pool,
                      label=f"map of the {name}", progress=progress,
                      axis_values=tuple((v,) for v in settings.values()))
    return folders


def _paper_record(problem, history, mapper):
    from .objective import Objective
    from .search import paper_x
    x0 = [float(v) for v in paper_x(problem)]
    for h in history:
        if h["feasible"] and h["x"] == x0:
            return h
    return mapper.map(Objective(problem), [x0])[0]


def _cmd_design(args) -> int:
    from . import report
    from .search import run_search
    from .verify import verify_designs
    t0 = time.perf_counter()
    problem = build_problem(args)
    if args.map_grid is None:  # the impacts' own box where there is one
        args.map_grid = "box" if problem.distribution.get("kind") == "box" else "quarter"
    if args.map_grid not in MAP_GRIDS:
        raise ValueError(f"--map-grid {args.map_grid!r} is invalid: use one of {MAP_GRIDS}")
    if args.map_grid != "none":
        _map_axes(problem, args.map_grid)  # (refused before the search, not after it)
    out = ensure_writable_dir(Path(args.out))
    lines = []

    def say(text):
        lines.append(text)
        print(text, flush=True)

    def progress(text):
        print(text, file=sys.stderr, flush=True)

    with _mapper(args) as mapper:
        search = run_search(problem, seed=args.seed, popsize=args.popsize,
                            generations=args.generations, mapper=mapper,
                            progress=None if args.no_progress else progress)
        paper = _paper_record(problem, search["history"], mapper)
        report.write_history(out, search["history"], problem.parameters)
        settings = {"popsize": args.popsize, "generations": args.generations,
                    "executor": mapper.describe()}
        best_json = report.write_best(out, problem, search, paper, args.seed, settings)
        report.plot_objective(out, search["history"], paper["objective"], problem.measure)
        best = search["best"]
        say(f"design: {len(search['history'])} candidates, {best_json['search']['evaluated']} "
            f"run, {search['wall_s']:.0f} s; {problem.measure} of max KE_N/2 / KE_I over "
            f"{len(problem.scales)} impacts:")
        say(f"  best  {best['objective']:.6g}  " + _settings_text(best["settings"]))
        say(f"  paper {paper['objective']:.6g}  (the paper's material)")
        if not args.no_verify:
            ver = verify_designs(problem, {"best": best["x"], "paper": paper["x"]},
                                 args.verify_samples, args.reference_samples, mapper)
            report.write_json(out / "verification.json", ver)
            for line in _verification_lines(ver):
                say(line)
    if args.map_grid != "none":
        folders = _maps(out, problem, {"best": best["x"], "paper": paper["x"]}, args.map_grid,
                        args.jobs, not args.no_progress)
        report.draw_maps(out, folders, {
            "best": "KE ratio of the best design (its linear control: the paper's)",
            "paper": "KE ratio of the paper's material"})
        say(f"  maps: {out / 'map_best.png'}, {out / 'map_paper.png'}")
    say(f"  wall {time.perf_counter() - t0:.0f} s; wrote {out}")
    report.write_text(out / "summary.txt", "\n".join(lines) + "\n")
    return 0


def _settings_text(settings: dict) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in settings.items())


def _verification_lines(ver: dict) -> list[str]:
    lines = [f"  verification on {ver['samples']} new impacts ({ver['reference_samples']} "
             "through the SciPy reference):"]
    for name, d in ver["designs"].items():
        lines.append(f"    {name:5s} {ver['measure']} {d['measure']:.6g} +- "
                     f"{d['bootstrap_se']:.2g} (bootstrap), tolerance moves it "
                     f"{d['tolerance_change']:.2g}; reference: "
                     f"{d['reference_measure']:.6g} vs core {d['core_measure_same_impacts']:.6g} "
                     f"on the first {ver['reference_samples']} impacts "
                     f"({d['reference_relative_difference']:.1e}), "
                     f"{d['reference_tail_measure']:.6g} with its values on the "
                     f"{len(d['tail_impacts'])} tail impacts "
                     f"({d['reference_tail_relative_difference']:.1e}); peak contact force "
                     f"{d['contact']['contact_force_max_N']:.4g} N at the centre")
    v = ver.get("verdict")
    if v:
        lines.append(f"    best - paper = {-v['difference']:.4g} "
                     f"({-100 * v['relative_improvement']:.1f} %), "
                     f"uncertainty {v['uncertainty']:.2g} ({v['rule']}): "
                     + ("the best beats the paper's material" if v["beats"] else
                        "NOT beyond the uncertainty")
                     + ("; the reference confirms it to 1e-3" if v["reference_confirms"] else
                        "; the reference does NOT confirm it to 1e-3"))
    return lines


def _floats(text: str) -> tuple:
    try:
        values = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        values = ()
    if not values:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers")
    return values


def register(subparsers) -> None:
    from bistable_absorber import READINGS
    p = subparsers.add_parser(
        "design", help="robust design search: material parameters that minimise what reaches "
        "the middle layer over an impact distribution", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--param", action="append", default=None, metavar="NAME=LO:HI",
                   help=f"a design parameter and its bounds (repeat): NAME one of "
                        f"{', '.join(DESIGNABLE)}")
    p.add_argument("--set", action="append", default=None, metavar="NAME=VALUE",
                   help="a parameter fixed at another value than the paper's (repeat)")
    p.add_argument("--mass-ratio", type=float, default=1.0, help="impacts: centre M/M0 (default 1)")
    p.add_argument("--velocity-ratio", type=float, default=1.0,
                   help="impacts: centre V/V0 (default 1)")
    p.add_argument("--spread", type=float, default=0.2, metavar="U",
                   help="impacts: M and V uniform within +-U of the centre (default 0.2)")
    p.add_argument("--samples", type=int, default=32,
                   help="impacts the search evaluates every candidate on (default 32)")
    p.add_argument("--impacts", default=None, metavar="FILE.csv",
                   help="an explicit impact sample instead (columns mass_ratio, velocity_ratio)")
    p.add_argument("--measure", default="cvar90",  # (argparse formats help with %)
                   help=f"{MEASURE_HELP} (default cvar90)".replace("%", "%%"))
    p.add_argument("--max-snap-force", type=float, default=None, metavar="F",
                   help="constraint: |F_L(u0)| <= F [N], the force a layer transmits before it "
                        "snaps (the paper's: 12.64 N)")
    p.add_argument("--max-strain", type=float, default=None, metavar="E",
                   help="constraint: |eps2| <= E, the second stable point within the cell's "
                        "stroke (the paper's: 0.449)")
    p.add_argument("--total-mass", default=None, metavar="X|LO:HI",
                   help="the chain's total mass N m [kg]: fixed (m = X / N) or bounded")
    p.add_argument("--total-length", default=None, metavar="X|LO:HI",
                   help="the chain's total length N a [m]: fixed (a = X / N) or bounded")
    p.add_argument("--backend", choices=("core", "fmu"), default="core",
                   help="the solver of the search's runs (default core; fmu: the same bits, "
                        "slower)")
    p.add_argument("--rtols", type=_floats, default=(1e-10, 1e-11, 1e-12, 1e-13, 1e-14),
                   metavar="LIST", help="each impact's tolerance ladder (default 1e-10 .. 1e-14)")
    p.add_argument("--target", type=float, default=1e-3,
                   help="each impact's value certified to this (default 1e-3)")
    p.add_argument("--reading", choices=sorted(READINGS), default=None,
                   help="the paper's parameter reading (default exact-roots)")
    p.add_argument("--seed", type=int, default=1, help="the search's seed (default 1)")
    p.add_argument("--popsize", type=int, default=8,
                   help="candidates per generation per parameter (default 8)")
    p.add_argument("--generations", type=int, default=12, help="generations (default 12)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="evaluate on a Dask cluster (tcp://host:8786 or local:N)")
    p.add_argument("--verify-samples", type=int, default=64,
                   help="new impacts the best and the paper's are verified on (default 64)")
    p.add_argument("--reference-samples", type=int, default=16,
                   help="of those, how many the SciPy reference reruns (default 16)")
    p.add_argument("--no-verify", action="store_true", help="skip the verification")
    p.add_argument("--map-grid", default=None,
                   help=f"the maps' grid: box ({BOX_CELLS} x {BOX_CELLS} over the impacts' "
                        "box, the default), quarter (the paper's range, 8 x 8: the default with "
                        "--impacts), paper (15 x 15) or none")
    p.add_argument("--out", default="out/design", help="output folder (default out/design)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_design)
