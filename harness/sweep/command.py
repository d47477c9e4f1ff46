"""The paper's sweeps (Fig. 2a undamped, Fig. 4a damped): KE ratio over a log grid of M/M0, V/V0.

    python -m harness sweep --damping undamped --out out/sweep_undamped
    python -m harness sweep --damping damped --out out/sweep_damped
    python -m harness sweep-compare out/cmp_fmu_undamped out/cmp_ref_undamped

Every cell runs both materials and is certified (harness/certify.py has the rules):

convergence  |r_k - r_{k-1}| / |r_k| for the last two tolerances of the ladder (default rtol
             1e-11 .. 1e-16, the core's precision floor); a cell climbs until two successive
             values agree to the target (1e-3), and `rtol` records the tolerance it needed.
robustness   the relative spread (max - min) / |mean| of ke_ratio over physically identical
             impacts, V scaled by 1 + k*1e-9 (k = -3..3). A spread above the target is
             measured again one decade tighter: if it shrinks (or grows) by more than 2x it is
             integration error and the cell climbs on; if it stays, it is the impact's own.
verdict      converged; sensitive (converged, with a tolerance-independent spread: hatched on
             the maps, its point value is one sample); chaotic (not converged at the floor,
             tolerance-independent spread); unresolved (neither). The last two are *flagged*,
             with the numbers in the `evidence` column.
local        with --uncertainty U: each cell's KE ratio over M, V sampled within +-U (16
             samples, each converged): median, p10, p90, min, max (columns local_*).

Axes beyond the (M, V) plane: --axis NAME=LIST (repeatable) over any chain parameter (eta, N,
b1, b2, b3, k_lin, m, K_c, a) or the impact's ratios (mass_ratio, velocity_ratio); LIST is
v1,v2,... or lin:START:STOP:K or log:START:STOP:K (harness/sweep/axes.py). --mass-ratio and
--velocity-ratio fix M/M0, V/V0 instead of a grid. Every combination is one row of sweep.csv,
with every chain parameter's value (columns N .. a); each point is checked before anything
runs, and a row reruns alone with `point --set NAME=VALUE ... --rtol RTOL --no-check`.

    python -m harness sweep --axis eta=0,0.164 --axis N=50,100 --axis b2=lin:1.15e7:1.25e7:3 \
        --mass-ratio 1 --velocity-ratio 1 --backend core --out out/sweep_axes

Where it runs: worker processes on this machine (default, --jobs), or a Dask cluster
(--scheduler tcp://HOST:8786, or local:N for a LocalCluster; docs/distributed.md). Grids: the
paper's 15 x 15 (--grid paper), finer with --grid-step 0.0625 or 0.03125 (the paper's points
kept), or explicit lists; --etas LIST adds a damping axis (one folder per eta + a combined CSV).

The sweep writes DIR/sweep.csv (one row per cell, appended as cells finish, so an interrupted
or partly failed sweep resumes: cells already done are kept, failed ones are retried) and
DIR/sweep.json (parameters, versions, tolerances, timing, summary). Cells run in worker
processes (spawn), all cores by default; each worker holds one FMU instance.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from bistable_absorber import DEFAULT_READING, READINGS

from .cell import (
    DEFAULT_SAMPLES,
    DAMPING,
    DEFAULT_ENSEMBLE,
    DEFAULT_ENSEMBLE_STEP,
    SETTLE,
    DEFAULT_RTOLS,
    DEFAULT_SWEEP_BACKEND,
    DEFAULT_TARGET,
    GRIDS,
    ODE45_RTOL,
    SWEEP_BACKENDS,
    SWEEP_FMU,
    CellConfig,
)
from .axes import AXIS_NAMES, parse_axis
from .compare import compare_sweeps, format_compare
from .grid import MIN_RTOL, check_config, grid_cells, step_exponents
from .runner import LocalPool, SweepInterrupted, run_sweep
from .store import _cell_key, ensure_sweep_fmu, sweep_lock, write_combined_csv, write_text
from .summary import format_summary
from ..fmu.build import display_path
from ..io_checks import ensure_writable_dir


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def _floats(text: str) -> tuple:
    try:
        values = tuple(float(x) for x in text.replace(" ", "").split(",") if x)
    except ValueError:
        values = ()
    if not values:  # an empty list would fall back to the default grid or ladder unnoticed
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers")
    return values


def _plane_and_axes(args, grid) -> tuple:
    """(log10 M/M0 values, log10 V/V0 values, chain axes, their values) from --axis,
    --mass-ratio, --velocity-ratio and the grid options; ValueError for two that clash."""
    axes = dict(parse_axis(spec) for spec in (args.axis or ()))
    if len(axes) < len(args.axis or ()):
        names = [parse_axis(spec)[0] for spec in args.axis]
        twice = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"--axis {twice[0]} is given twice: give each axis once, with all "
                         "its values")
    if "eta" in axes and (args.eta is not None or args.etas is not None):
        raise ValueError("--axis eta and --eta/--etas are both given: give one (--axis eta "
                         "puts every eta's rows in one sweep.csv)")
    if axes and args.etas is not None:
        raise ValueError("--etas and --axis are both given: use --axis eta=LIST beside the "
                         "other axes (one sweep.csv for all)")
    plane = []
    for name, fixed, explicit, what in (
            ("mass_ratio", args.mass_ratio, args.log10_mass_ratios, "--log10-mass-ratios"),
            ("velocity_ratio", args.velocity_ratio, args.log10_velocity_ratios,
             "--log10-velocity-ratios")):
        given = [opt for opt, v in ((f"--axis {name}", name in axes),
                                    (f"--{name.replace('_', '-')}", fixed is not None),
                                    (what, explicit is not None)) if v]
        if len(given) > 1:
            raise ValueError(f"{' and '.join(given)} are both given: give one")
        ratios = axes.pop(name, None) or ((fixed,) if fixed is not None else None)
        if ratios is None:
            plane.append(explicit or grid)
            continue
        for r in ratios:
            if not (math.isfinite(r) and r > 0):
                raise ValueError(f"{given[0]}: {r!r} is invalid: a ratio must be a number > 0")
        plane.append(tuple(math.log10(r) for r in ratios))
    return plane[0], plane[1], tuple(axes), tuple(axes.values())


def _eta_folder(eta: float) -> str:
    """The folder of one eta of --etas: eta_0, eta_0.164, eta_1e-05."""
    return f"eta_{eta:g}"


def _cmd_sweep(args) -> int:
    if args.grid not in GRIDS:
        raise ValueError(f"grid = {args.grid!r} is invalid: use one of {sorted(GRIDS)}")
    grid = GRIDS[args.grid] if args.grid_step is None else step_exponents(args.grid_step)
    m_exp, v_exp, axes, axis_values = _plane_and_axes(args, grid)
    # the default ladder stops where the backend stops honouring rtol (reference: 2.2e-14)
    default_rtols = ((ODE45_RTOL,) if args.backend == "ode45"
                     else tuple(r for r in DEFAULT_RTOLS if r >= MIN_RTOL[args.backend]))
    if args.etas is not None and args.eta is not None:
        raise ValueError("--eta and --etas are both given: give one (--etas LIST sweeps each "
                         "eta into its own folder)")
    etas = (DAMPING[args.damping] if args.eta is None else args.eta,) if args.etas is None else \
        tuple(dict.fromkeys(args.etas))
    configs = [CellConfig(backend=args.backend, eta=eta, rtols=tuple(args.rtols or default_rtols),
                          target=args.target, ensemble=args.ensemble,
                          ensemble_step=args.ensemble_step, settle=args.settle or None,
                          uncertainty=args.uncertainty or 0.0,
                          samples=args.samples, reading=args.reading, fmu_path=args.fmu,
                          axes=axes)
               for eta in etas]
    if args.fmu:  # a named FMU must exist, whatever the backend (only the default is built)
        ensure_sweep_fmu(args.fmu)
    if args.scheduler is not None and args.jobs is not None:
        raise ValueError("--jobs and --scheduler are both given: --jobs sizes the local pool; "
                         "on a cluster its workers decide (--scheduler local:N for N processes "
                         "here)")
    if args.scheduler is not None:
        from .dask_runner import DaskExecutor
        executor = DaskExecutor(args.scheduler)  # the address is checked here, reached later
    else:
        executor = LocalPool(args.jobs)
    if args.etas is None:
        out = Path(args.out or f"out/sweep_{args.damping}")
        with executor:
            return _one_sweep(out, configs[0], m_exp, v_exp, args, executor,
                              f"{args.damping} {args.backend}", axis_values=axis_values)
    return _eta_sweeps(Path(args.out or "out/sweep_etas"), configs, m_exp, v_exp, args, executor)


def _one_sweep(out: Path, config: CellConfig, m_exp, v_exp, args, executor, label: str,
               announce: bool = True, axis_values: tuple = ()) -> int:
    """One sweep folder: 0 done, 1 done with failed cells, 130 interrupted (its summary.txt
    written either way). (run_sweep checks the configuration, the grid and --out before
    computing.)"""
    try:
        record = run_sweep(out, config, m_exp, v_exp, fresh=args.fresh,
                           progress=not args.no_progress, label=label, executor=executor,
                           axis_values=axis_values)
    except SweepInterrupted as stop:
        write_text(out / "summary.txt", format_summary(stop.record) + "\n")
        t = stop.record["timing"]
        print(f"interrupted: {t['cells_left']} of {stop.record['grid']['n_cells']} cells left; "
              f"the finished ones are in {out / 'sweep.csv'}; run the same command again "
              "to resume", file=sys.stderr)
        return 130
    text = format_summary(record)
    print(text)
    write_text(out / "summary.txt", text + "\n")
    if announce:
        print(f"wrote {out / 'sweep.csv'} and {out / 'sweep.json'}")
    return 0 if record["summary"]["n_failed"] == 0 else 1


def _eta_sweeps(out: Path, configs: list, m_exp, v_exp, args, executor) -> int:
    """--etas: one sweep folder per eta (OUT/eta_<eta>/, each resumable on its own) on one
    executor, then OUT/sweep_etas.csv, their rows of this grid together (written also when a
    sweep is interrupted or fails). OUT is held for the whole run."""
    for config in configs:  # refused before any folder is made, as a single sweep's are
        check_config(config)
    keys = [_cell_key(*c) for c in grid_cells(m_exp, v_exp)]
    folders = [out / _eta_folder(c.eta) for c in configs]
    if len(set(folders)) < len(folders):
        raise ValueError(f"--etas {','.join(f'{c.eta!r}' for c in configs)}: two values share a "
                         "folder name (eta_%g): give distinct values")
    out = ensure_writable_dir(out)
    rc = 0
    with sweep_lock(out), executor:
        try:
            for config, folder in zip(configs, folders):
                print(f"eta {config.eta:g} N s/m -> {folder}")
                code = _one_sweep(folder, config, m_exp, v_exp, args, executor,
                                  f"eta {config.eta:g} {config.backend}", announce=False)
                rc = max(rc, code)
                if code == 130:
                    break
        finally:
            n = write_combined_csv(out / "sweep_etas.csv", folders, keys)
            text = "\n\n".join(f"eta {c.eta:g} N s/m ({f.name}):\n" + (f / "summary.txt").read_text()
                               for c, f in zip(configs, folders) if (f / "summary.txt").is_file())
            write_text(out / "summary.txt", text + "\n")
    print(f"wrote {len(folders)} sweep folders ({', '.join(f.name for f in folders)}) and "
          f"{out / 'sweep_etas.csv'} ({n} rows)")
    return rc


def _cmd_compare(args) -> int:
    cmp = compare_sweeps(args.a, args.b, tol=args.tol, quality_dir=args.quality)
    text = format_compare(cmp)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(cmp, indent=1))
    return 0 if not cmp["disagree"] and cmp["n_common"] > 0 else 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="the paper's KE-ratio sweep (Fig. 2a / 4a) with convergence and robustness",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--damping", choices=sorted(DAMPING), default="undamped",
                   help="undamped (eta = 0) or damped (eta = 0.164 N s/m)")
    p.add_argument("--eta", type=float, default=None, help="override eta [N s/m]")
    p.add_argument("--backend", choices=SWEEP_BACKENDS, default=DEFAULT_SWEEP_BACKEND,
                   help="fmu (default: the FMU through fmpy), core (numba core directly), "
                        "reference (SciPy solve_ivp DOP853, slow) or ode45 (our re-implementation "
                        "of MATLAB's ode45, harness/reference/ode45.py: Dormand-Prince 5(4) with "
                        "MATLAB's max-norm error test, step-size control and Refine 4 output, "
                        "at MATLAB's defaults rtol 1e-3, atol 1e-6)")
    p.add_argument("--grid", default="paper", help=f"named grid: {', '.join(GRIDS)} (default paper, 15 x 15)")
    p.add_argument("--log10-mass-ratios", type=_floats, default=None, metavar="LIST",
                   help="explicit log10(M/M0) values, e.g. --log10-mass-ratios=-1,-0.875 (overrides --grid)")
    p.add_argument("--log10-velocity-ratios", type=_floats, default=None, metavar="LIST",
                   help="explicit log10(V/V0) values (overrides --grid)")
    p.add_argument("--rtols", type=_floats, default=None, metavar="LIST",
                   help=f"tolerance ladder, loosest first, strictly decreasing (default "
                        f"{','.join(f'{r:g}' for r in DEFAULT_RTOLS)}, for --backend reference "
                        f"down to {MIN_RTOL['reference']:.3g} only; for --backend ode45: 1e-3 "
                        "with atol 1e-6)")
    p.add_argument("--target", type=float, default=DEFAULT_TARGET,
                   help="convergence / robustness threshold (default 1e-3)")
    p.add_argument("--ensemble", type=int, default=DEFAULT_ENSEMBLE,
                   help="ensemble half-width K: V * (1 + k*step), k = -K..K (default 3; 0 = none)")
    p.add_argument("--ensemble-step", type=float, default=DEFAULT_ENSEMBLE_STEP,
                   help="relative V step of the ensemble (default 1e-9)")
    p.add_argument("--settle", type=float, default=SETTLE, metavar="F",
                   help=f"the ensemble's nearest member settles it where it and the value agree "
                        f"to F * target, and a spread above the target is looked at again one "
                        f"decade tighter with only the members that set it (docs/numerics.md; "
                        f"default {SETTLE:g}; 0 = the whole ensemble at every tolerance, as "
                        "sweeps before either shortcut did)")
    p.add_argument("--uncertainty", type=float, default=None, metavar="U",
                   help="also the local distribution of every cell: M and V sampled within +-U "
                        "(relative, e.g. 0.01), each sample converged (columns local_*)")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                   help=f"samples per cell for --uncertainty (default {DEFAULT_SAMPLES})")
    p.add_argument("--reading", choices=sorted(READINGS), default=DEFAULT_READING,
                   help=f"the paper's parameter reading (default {DEFAULT_READING})")
    p.add_argument("--grid-step", type=float, default=None, metavar="STEP",
                   help="the paper's range 10^-1..10^0.75 in steps of STEP decades, which must "
                        "divide 0.125 so that the paper's points are kept (0.0625: 29 x 29, "
                        "0.03125: 57 x 57; overrides --grid)")
    p.add_argument("--etas", type=_floats, default=None, metavar="LIST",
                   help="a damping axis: one sweep per eta [N s/m], e.g. --etas 0,0.082,0.164, "
                        "each in OUT/eta_<eta>/, and their rows together in OUT/sweep_etas.csv "
                        "(default OUT: out/sweep_etas)")
    p.add_argument("--axis", action="append", default=None, metavar="NAME=LIST",
                   help=f"an axis beyond the (M, V) plane (repeat for more): NAME one of "
                        f"{', '.join(AXIS_NAMES)}; LIST v1,v2,... or lin:START:STOP:K or "
                        "log:START:STOP:K (e.g. --axis b2=log:1.1e7:1.3e7:5 --axis N=50,100); "
                        "every combination is one row")
    p.add_argument("--mass-ratio", type=float, default=None, metavar="R",
                   help="fix M/M0 = R instead of a grid axis (e.g. 1: the nominal impact)")
    p.add_argument("--velocity-ratio", type=float, default=None, metavar="R",
                   help="fix V/V0 = R instead of a grid axis")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the cells on a Dask cluster: the address of its scheduler "
                        "(tcp://host:8786), or local:N to start a LocalCluster of N worker "
                        "processes here; this process still writes --out alone (needs the "
                        "'distributed' extra; docs/distributed.md)")
    p.add_argument("--fmu", default=None, help=f"FMU for --backend fmu (default {display_path(SWEEP_FMU)}, built if missing)")
    p.add_argument("--out", default=None, help="output folder (default out/sweep_DAMPING)")
    p.add_argument("--fresh", action="store_true", help="discard an earlier sweep in --out instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    c = subparsers.add_parser("sweep-compare", help="compare two sweeps cell by cell")
    c.add_argument("a", help="folder of the first sweep (its sweep.csv)")
    c.add_argument("b", help="folder of the second sweep")
    c.add_argument("--tol", type=float, default=DEFAULT_TARGET, help="agreement threshold (default 1e-3)")
    c.add_argument("--quality", default=None,
                   help="folder of a full sweep whose robustness column judges sensitive cells")
    c.add_argument("--json", default=None, help="also write the comparison as JSON here")
    c.set_defaults(func=_cmd_compare)
