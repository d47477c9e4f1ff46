"""The ``bench`` command (``python -m harness bench``): the work-precision diagrams by default
(work_precision.py), or one of the narrower measurements it names: ``--profile-step``
(step_profile.py), ``--profile-fmu`` (fmu_profile.py), ``--comm-step`` (comm_step.py),
``--recheck-sweeps`` (sweep_recheck.py).

Its help is work_precision.py's docstring.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from . import work_precision
from .work_precision import format_table, run_bench


def _sweep_fmu(out) -> Path:
    """The sweep build (no per-layer outputs) the bench times by default, made in ``out``."""
    from ..fmu.build import build
    return build(Path(out) / "BistableAbsorber_sweep.fmu", outputs=())


def _cmd_bench(args) -> int:
    if args.profile_step:
        from .step_profile import profile_step
        profile_step()
        return 0
    if args.profile_fmu:
        from .fmu_profile import profile_fmu
        profile_fmu(args.out, baseline=args.baseline)
        return 0
    if args.comm_step and (args.self_contained or args.fmi3_in_c):
        from . import c_hosts
        fmu = args.fmu or _sweep_fmu(args.out)
        if args.self_contained:
            rows = c_hosts.self_contained(args.self_contained, fmu)
            titles, name = {"default": "default build", "self_contained": "self-contained"}, \
                "comm_step_self_contained.md"
        else:
            rows = c_hosts.fmi3_against_fmi2(args.fmi3_in_c, fmu)
            titles, name = {"fmi2": "FMI 2.0 build", "fmi3": "FMI 3.0 build"}, \
                "comm_step_fmi3_in_c.md"
        table = c_hosts.format_rows(rows, titles)
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / name).write_text(table + "\n")
        print(table)
        return 0
    if args.comm_step:
        from .comm_step import format_rows, measure
        from .comm_step import floor_fmu, libcosim_floor, measure_libcosim
        paths = {"this": args.fmu or _sweep_fmu(args.out)}
        if args.against:
            paths["against"] = args.against
        floor = floor_fmu(args.out) if args.libcosim else None
        rows = measure(paths)
        table_extra = ""
        if args.libcosim:
            rows.update(measure_libcosim(paths))
            table_extra = (f"\n\nlibcosim's own cost of a step (the kinematic carriage alone, "
                           f"a step of ~10 flops in C): {libcosim_floor(floor):.1f} us at "
                           "10,000 steps")
        table = format_rows(rows) + table_extra
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "comm_step.md").write_text(table + "\n")
        print(table)
        return 0
    if args.recheck_sweeps is not None:
        from .sweep_recheck import recheck
        recheck(args.recheck_sweeps)
        return 0
    res = run_bench(args.out, quick=args.quick, fmu_path=args.fmu, baseline=args.baseline)
    table = format_table(res)
    (Path(args.out) / "speed_ratios.md").write_text(table + "\n")
    print(table)
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="work-precision diagrams and speed ratios at equal error "
                       "(a few minutes)", description=work_precision.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/bench", help="output folder (default out/bench)")
    p.add_argument("--fmu", default=None, help="FMU to time (default: a sweep build made in --out)")
    p.add_argument("--quick", action="store_true", help="fewer solve_ivp tolerances")
    p.add_argument("--baseline", default=None, metavar="DIR",
                   help="also time the core of the checkout DIR (e.g. an older commit's "
                        "worktree) side by side, in a child process")
    p.add_argument("--recheck-sweeps", type=int, default=None, metavar="K",
                   help="only rerun K cells of each committed sweep with this core and compare "
                        "(harness/bench/sweep_recheck.py)")
    p.add_argument("--profile-step", action="store_true",
                   help="only profile one core step part by part (harness/bench/step_profile.py)")
    p.add_argument("--profile-fmu", action="store_true",
                   help="only time each FMI call of a run against the core's run: the FMU's "
                        "fixed cost per run (harness/bench/fmu_profile.py)")
    p.add_argument("--comm-step", action="store_true",
                   help="only time the communication step through fmpy: one impact in 1 .. "
                        "10,000 steps (harness/bench/comm_step.py)")
    p.add_argument("--libcosim", action="store_true",
                   help="with --comm-step: also in libcosim's fixed-step master (libcosimpy), and "
                        "libcosim's own cost of a step (a carriage FMU whose step is ~10 flops)")
    p.add_argument("--against", default=None, metavar="FMU",
                   help="with --comm-step: also time this FMU (e.g. an older build), alternated "
                        "with --fmu in one process")
    p.add_argument("--self-contained", default=None, metavar="FMU",
                   help="with --comm-step: time this self-contained build in the C host on a "
                        "machine without Python (a mount namespace) against --fmu (default: the "
                        "sweep build) in the same host outside it, alternated "
                        "(harness/bench/c_hosts.py)")
    p.add_argument("--fmi3-in-c", default=None, metavar="FMU3",
                   help="with --comm-step: time this FMI 3.0 build in the FMI 3.0 C host against "
                        "--fmu (an FMI 2.0 build; default: the sweep build) in the FMI 2.0 C "
                        "host, alternated: the FMU's own cost, no fmpy (harness/bench/c_hosts.py)")
    p.set_defaults(func=_cmd_bench)
