"""The ``cosim`` sub-command of ``python -m harness`` (``register``, ``_cmd_cosim``)."""
from __future__ import annotations

import json
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..fmu.build import build_command
from ..hosts.fmpy_host import check_fmu_file
from ..io_checks import ensure_writable_dir
from .fmus import build_absorber, build_carriage
from .libcosim_master import run_libcosim
from .master import DEFAULT_METHOD, METHODS, ORDERS, CoSimulation
from .plots import plot_error_vs_step, plot_histories, plot_port_error_vs_step
from .port_study import COMBINATIONS, DEFAULT_PORT_STEPS, MASTERS, port_study, recommend
from .ports import DEFAULT_PORT, PORTS
from .scenario import Scenario
from .study import DEFAULT_STEPS, RECOMMENDED_STEP_S, SCHEMES, compare, error_vs_step, recommend_step
from .system_ode import monolithic


def _fmus(args, build_dir, port_name=None) -> tuple[Path, Path]:
    """The FMUs given (checked first, to be FMU files), or built into build_dir for the port
    (default: --port)."""
    port_name = port_name or getattr(args, "port", DEFAULT_PORT)
    absorber = carriage = None
    flag = "--force-input" if port_name == "force" else "--drive-input"
    if args.absorber_fmu:
        absorber = check_fmu_file(args.absorber_fmu, f"give one built with the {port_name} port "
                                  f"(`{build_command()} {flag}`), or leave out --absorber-fmu")
    if args.carriage_fmu:
        carriage = check_fmu_file(args.carriage_fmu, "leave out --carriage-fmu to build one")
    extra = () if port_name == DEFAULT_PORT else (port_name,)  # the force port: as before
    return (absorber or build_absorber(build_dir, args.n_layers, *extra),
            carriage or build_carriage(build_dir, *extra))


def _scenario(args) -> Scenario:
    kw = {k: getattr(args, k) for k in ("M", "Mc", "V", "k_s", "c_s", "g", "eta", "t_stop",
                                        "material", "n_layers") if getattr(args, k) is not None}
    return Scenario(**kw)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o))


def _sweep_ports(args, sc, out, ref) -> int:
    """--sweep-ports: both ports in both masters against H (port_study)."""
    if args.absorber_fmu or args.carriage_fmu:
        raise ValueError("--sweep-ports builds the FMUs of both ports: leave out --absorber-fmu "
                         "and --carriage-fmu")
    steps = tuple(float(s) for s in args.steps.split(",")) if args.steps else DEFAULT_PORT_STEPS
    with tempfile.TemporaryDirectory(prefix="cosim_fmus_") as build:
        fmus = {p: _fmus(args, build, p) for p in PORTS}

        def progress(row):
            if not args.json:
                print(f"  {row['port']:9s} {row['master']:8s} H = {row['H']:8.1e} s  peak Fc "
                      f"{row['rel_err_peak_contact_force']:+.3e}  KE_mid_max "
                      f"{row['rel_err_ke_mid_max']:+.3e}  {'UNSTABLE' if row['unstable'] else ''}"
                      f"  ({row['wall_s']:.2f} s)", flush=True)
        study = port_study(sc, fmus, steps, ref=ref, progress=progress)
    study["recommended_step"] = {f"{p}/{m}": recommend(study, p, m, args.target)
                                 for p, m in COMBINATIONS}
    (out / "cosim_ports_error_vs_step.json").write_text(json.dumps(study, indent=1,
                                                                   default=_json_default))
    plot = plot_port_error_vs_step(study, out / "cosim_ports_error_vs_step.png", args.target)
    if args.json:
        print(json.dumps(study, default=_json_default))
        return 0
    print(f"largest step with both errors < {args.target:g} (and at all smaller steps):")
    for key, h in study["recommended_step"].items():
        print(f"  {key:20s} {h if h is not None else 'none in the grid'}")
    print("convergence order between successive steps [least-squares slope over all] "
          "(peak Fc; KE_mid_max):")
    for key, orders in sorted(study["orders"].items()):
        fc, ke = (" ".join(f"{o['order']:.1f}" for o in orders[q]["pairs"])
                  + (f" [{orders[q]['slope']:.2f}]" if orders[q]["slope"] is not None else "")
                  for q in ("peak_contact_force", "ke_mid_max"))
        print(f"  {key:20s} {fc};  {ke}")
    print(f"wrote {plot} and {out / 'cosim_ports_error_vs_step.json'}")
    return 0


def _run_libcosim(args, sc, out, ref, build) -> int:
    """--master libcosim: one run in libcosim's fixed-step master."""
    absorber, carriage = _fmus(args, build)
    res = run_libcosim(sc, args.step, absorber, carriage, args.port)
    summary = {**res, "scenario": asdict(sc)}
    if ref is not None:
        summary["reference"] = {k: ref[k] for k in ("peak_contact_force", "ke_mid_max", "rtol")}
        summary.update(compare(res, ref, sc))
    (out / "cosim_result.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    if args.json:
        print(json.dumps(summary, default=_json_default))
        return 0
    print(f"libcosim fixed-step master, {args.port} port, H = {args.step:g} s, {res['steps']} "
          f"steps, wall {res['wall_s']:.2f} s")
    print(f"  peak contact force  {res['peak_contact_force']:.6f} N (the absorber's "
          f"contact_force_max; sampled at the communication points: "
          f"{res['contact_force_sampled_max']:.6f} N)")
    print(f"  max KE at layer N/2 {res['ke_mid_max']:.6e} J")
    if ref is not None:
        print(f"  relative error: peak force {summary['rel_err_peak_contact_force']:+.2e}, "
              f"KE_mid_max {summary['rel_err_ke_mid_max']:+.2e}"
              f"{'  UNSTABLE' if summary['unstable'] else ''}")
    print(f"wrote {out / 'cosim_result.json'}")
    return 0


def _cmd_cosim(args) -> int:
    import warnings
    sc = _scenario(args)
    out = ensure_writable_dir(args.out)  # before computing, not after
    if args.sweep_ports or args.master == "libcosim":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = None if args.no_reference else monolithic(sc, rtol=args.reference_rtol)
        if args.sweep_ports:
            return _sweep_ports(args, sc, out, ref)
        with tempfile.TemporaryDirectory(prefix="cosim_fmus_") as build:
            return _run_libcosim(args, sc, out, ref, build)
    with tempfile.TemporaryDirectory(prefix="cosim_fmus_") as build:
        absorber, carriage = _fmus(args, build)
        cosim = CoSimulation(absorber, carriage)  # extracts both: the .fmu files are done with
    fmus = {"absorber": str(absorber) if args.absorber_fmu else "built for this run",
            "carriage": str(carriage) if args.carriage_fmu else "built for this run"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in rejected trial steps
        ref = None if args.no_reference else monolithic(sc, rtol=args.reference_rtol,
                                                        record_dt=None if args.sweep else 2e-5)
    if args.sweep:
        steps = tuple(float(s) for s in args.steps.split(",")) if args.steps else DEFAULT_STEPS

        def progress(row):
            if not args.json:
                print(f"  H = {row['H']:8.1e} s  {row['scheme']:30s} peak Fc {row['rel_err_peak_contact_force']:+.3e}"
                      f"  KE_mid_max {row['rel_err_ke_mid_max']:+.3e}  "
                      f"{'UNSTABLE' if row['unstable'] else ''}  ({row['wall_s']:.2f} s)", flush=True)
        study = error_vs_step(sc, cosim, steps, ref=ref, progress=progress)
        study["recommended_step"] = {label: recommend_step(study, args.target, label)
                                     for label, _, _ in SCHEMES}
        (out / "cosim_error_vs_step.json").write_text(json.dumps(study, indent=1,
                                                                 default=_json_default))
        plot = plot_error_vs_step(study, out / "cosim_error_vs_step.png", args.target)
        if args.json:
            print(json.dumps(study, default=_json_default))
        else:
            print(f"largest step with both errors < {args.target:g} (and at all smaller steps):")
            for label, h in study["recommended_step"].items():
                print(f"  {label:30s} {h if h is not None else 'none in the grid'}")
            print(f"wrote {plot} and {out / 'cosim_error_vs_step.json'}")
        return 0
    H = args.step
    res = cosim.run(sc, H, args.method, args.order, record=True,
                    max_force_change=args.max_force_change,
                    carriage_max_step=args.carriage_max_step)
    summary = {k: v for k, v in res.items() if k != "series"}
    summary["scenario"] = asdict(sc)
    summary["fmus"] = fmus
    if ref is not None:
        summary["reference"] = {k: ref[k] for k in ("peak_contact_force", "ke_mid_max", "rtol",
                                                    "wall_s", "contact_changes")}
        summary.update(compare(res, ref, sc))
        if "series" in ref:
            plot_histories(sc, res, ref, out / "cosim_histories.png")
    (out / "cosim_result.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    series = res["series"]
    cols = ("t", "y_striker", "v_striker", "y_carriage", "v_carriage", "F_ext")
    np.savetxt(out / "cosim_series.csv", np.column_stack([series[c] for c in cols]),
               delimiter=",", header=",".join(cols), comments="")
    if args.json:
        print(json.dumps(summary, default=_json_default))
        return 0
    print(f"{res['method']}{' (' + res['order'] + ')' if res['order'] else ''} co-simulation, "
          f"{res['port']} port, "
          f"H = {H:g} s, {res['steps']} steps, {res['rollbacks']} rollbacks, "
          f"wall {res['wall_s']:.2f} s")
    print(f"  peak contact force  {res['peak_contact_force']:.6f} N at t = "
          f"{res['t_peak_contact_force'] * 1e3:.4f} ms")
    print(f"  max KE at layer N/2 {res['ke_mid_max']:.6e} J at t = {res['t_ke_mid_max'] * 1e3:.4f} ms")
    if ref is not None:
        print(f"  monolithic (solve_ivp DOP853, rtol {ref['rtol']:g}, {ref['wall_s']:.2f} s): "
              f"{ref['peak_contact_force']:.6f} N, {ref['ke_mid_max']:.6e} J")
        print(f"  relative error: peak force {summary['rel_err_peak_contact_force']:+.2e}, "
              f"KE_mid_max {summary['rel_err_ke_mid_max']:+.2e}"
              f"{'  UNSTABLE' if summary['unstable'] else ''}")
    print(f"wrote {out / 'cosim_result.json'}, {out / 'cosim_series.csv'}"
          + (f", {out / 'cosim_histories.png'}" if ref is not None else ""))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "cosim", help="couple the absorber FMU to a drop-carriage FMU; check against one ODE",
        description="Co-simulate the absorber FMU (with the F_ext port) and the drop-tower "
                    "carriage FMU on fmpy, and compare with the same system solved as one "
                    "monolithic ODE (docs/cosim.md).")
    p.add_argument("--step", type=float, default=RECOMMENDED_STEP_S,
                   help=f"communication step H [s] (default {RECOMMENDED_STEP_S:g})")
    p.add_argument("--port", choices=PORTS, default=DEFAULT_PORT,
                   help="coupling port: force (F_ext <- the carriage's F_striker) or kinematic "
                        "(the absorber's drive <- the carriage's motion; docs/cosim.md)")
    p.add_argument("--master", choices=MASTERS, default="project",
                   help="the project's fixed-step master on fmpy, or libcosim's (libcosimpy; "
                        "Jacobi, no rollback)")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD)
    p.add_argument("--order", choices=ORDERS, default="absorber-first",
                   help="Gauss-Seidel order (default absorber-first)")
    p.add_argument("--carriage-max-step", type=float, default=0.0, metavar="S",
                   help="the carriage discards steps longer than this [s] (exercises the "
                        "rollback path; default 0 = never)")
    p.add_argument("--max-force-change", type=float, default=None, metavar="N",
                   help="retry a step (rollback, half the step) whose interface force changes "
                        "by more than this [N]")
    p.add_argument("--out", default="out/cosim", help="output folder (default out/cosim)")
    p.add_argument("--sweep", action="store_true",
                   help="error against the step for all schemes: cosim_error_vs_step.png/.json")
    p.add_argument("--sweep-ports", action="store_true",
                   help="error against the step for both ports in both masters (Jacobi): "
                        "cosim_ports_error_vs_step.png/.json")
    p.add_argument("--steps", default=None,
                   help="comma-separated steps for --sweep or --sweep-ports")
    p.add_argument("--target", type=float, default=1e-3, help="relative error target (default 1e-3)")
    p.add_argument("--no-reference", action="store_true", help="skip the monolithic reference")
    p.add_argument("--reference-rtol", type=float, default=1e-12)
    p.add_argument("--absorber-fmu", default=None, help="absorber FMU with F_ext (default: build one)")
    p.add_argument("--carriage-fmu", default=None, help="carriage FMU (default: build one)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    for name, unit in (("M", "kg"), ("Mc", "kg"), ("V", "m/s"), ("k_s", "N/m"), ("c_s", "N s/m"),
                       ("g", "m/s^2"), ("eta", "N s/m"), ("t_stop", "s")):
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, default=None,
                       help=f"scenario {name} [{unit}] (default: Scenario's)")
    p.add_argument("--material", choices=("bistable", "linear"), default=None)
    p.add_argument("--n-layers", type=int, default=100)
    p.set_defaults(func=_cmd_cosim)
