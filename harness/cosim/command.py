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
from .ports import DEFAULT_PORT, PORTS, RECOMMENDED_PORT, port
from .scenario import Scenario
from .study import DEFAULT_STEPS, SCHEMES, compare, error_vs_step, recommend_step
from .system_ode import monolithic


def _fmus(args, build_dir, port_name=None) -> tuple[Path, Path]:
    """The FMUs given (checked first, to be FMU files), or built into build_dir for the port
    (default: --port), self-contained with --self-contained."""
    port_name = port_name or getattr(args, "port", DEFAULT_PORT)
    absorber = carriage = None
    flag = "--force-input" if port_name == "force" else "--drive-input"
    if args.absorber_fmu:
        absorber = check_fmu_file(args.absorber_fmu, f"give one built with the {port_name} port "
                                  f"(`{build_command()} {flag}`), or leave out --absorber-fmu")
    if args.carriage_fmu:
        carriage = check_fmu_file(args.carriage_fmu, "leave out --carriage-fmu to build one")
    extra = () if port_name == DEFAULT_PORT else (port_name,)  # the force port: as before
    self_contained = getattr(args, "self_contained", False)
    return (absorber or build_absorber(build_dir, args.n_layers, *extra,
                                       self_contained=self_contained),
            carriage or build_carriage(build_dir, *extra, self_contained=self_contained))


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


def _write_ssp(args, sc) -> int:
    """--ssp OUT.ssp: the system as an SSP package (ssp.py), nothing run."""
    from .ssp import write_ssp
    if args.connect and not args.partner:
        raise ValueError("--connect needs --partner X.fmu (the FMU the absorber is joined to)")
    if args.partner:
        check_fmu_file(args.partner, "give the partner FMU of your system")
        if not args.connect:
            raise ValueError("--partner needs its connections: --connect partner.OUTPUT="
                             "absorber.INPUT (repeat; docs/cosim.md, 'Wiring')")
    fmus = None
    if args.absorber_fmu or args.carriage_fmu:
        with tempfile.TemporaryDirectory(prefix="cosim_fmus_") as build:
            fmus = _fmus(args, build)
            path = write_ssp(args.ssp, sc, args.port, args.step, fmus=fmus,
                             partner=args.partner, partner_connections=args.connect)
    else:
        path = write_ssp(args.ssp, sc, args.port, args.step, partner=args.partner,
                         partner_connections=args.connect, self_contained=args.self_contained)
    built = "" if not args.self_contained else (
        f"; the FMUs built for it self-contained, {path.stat().st_size / 1e6:.0f} MB: "
        "they run on a machine without Python")
    print(f"wrote {path} (SSP 1.0: {args.port} port, H = {args.step:g} s{built}; run it with "
          f"`python -m harness cosim --from-ssp {path}` or any SSP tool, e.g. libcosim; "
          f"OMSimulator takes the stop time from its command line only: `OMSimulator "
          f"--stopTime={sc.t_stop!r} {path}`)")
    return 0


def _run_ssp(args, out) -> int:
    """--from-ssp X.ssp: run a package as it stands, in the project's master or libcosim's."""
    from .libcosim_master import run_libcosim_ssp
    from .ssp import read_ssp, run_in_project_master, scenario_of
    ssp = read_ssp(args.from_ssp)
    if args.master == "libcosim":
        res = run_libcosim_ssp(args.from_ssp)
        ke, fc = res["absorber"]["KE_mid_max"], res["absorber"]["contact_force_max"]
    else:
        res = run_in_project_master(args.from_ssp)
        ke, fc = res["ke_mid_max"], res["peak_contact_force"]
    summary = {"master": args.master, "ke_mid_max": ke, "peak_contact_force": fc,
               "t_end": res["t_end"], "wall_s": res["wall_s"], "step": ssp["step"]}
    if not args.no_reference and set(ssp["components"]) == {"absorber", "carriage"}:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = monolithic(scenario_of(ssp)[0], rtol=args.reference_rtol)
        summary["reference"] = {k: ref[k] for k in ("peak_contact_force", "ke_mid_max", "rtol")}
        for k in ("peak_contact_force", "ke_mid_max"):
            summary[f"rel_err_{k}"] = summary[k] / ref[k] - 1.0
    (out / "cosim_result.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    if args.json:
        print(json.dumps(summary, default=_json_default))
        return 0
    print(f"{args.from_ssp} in the {summary['master']} master as it stands, H = "
          f"{summary['step']:g} s, wall {summary['wall_s']:.2f} s")
    print(f"  peak contact force  {summary['peak_contact_force']:.6f} N")
    print(f"  max KE at layer N/2 {summary['ke_mid_max']:.6e} J")
    if "reference" in summary:
        print(f"  relative error against the monolithic ODE: peak force "
              f"{summary['rel_err_peak_contact_force']:+.2e}, KE_mid_max "
              f"{summary['rel_err_ke_mid_max']:+.2e}")
    print(f"wrote {out / 'cosim_result.json'}")
    return 0


def _cmd_cosim(args) -> int:
    import warnings
    if args.step is None:
        args.step = port(args.port).recommended_step
    sc = _scenario(args)
    if args.self_contained and not args.ssp:
        raise ValueError("--self-contained applies to --ssp OUT.ssp (the package's FMUs): "
                         "give --ssp, or leave out --self-contained")
    if args.ssp:
        return _write_ssp(args, sc)
    out = ensure_writable_dir(args.out)  # before computing, not after
    if args.from_ssp:
        return _run_ssp(args, out)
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
        "cosim", help="couple the absorber FMU to a drop-carriage FMU; check against one ODE; "
                      "write the system as an SSP package",
        description="Co-simulate the absorber FMU and the drop-tower carriage FMU (by default "
                    "the kinematic port at its recommended step), and compare with the same "
                    "system solved as one monolithic ODE; or write the system as an SSP 1.0 "
                    "package any SSP tool runs unchanged (--ssp), and run one (--from-ssp) "
                    "(docs/cosim.md).")
    p.add_argument("--step", type=float, default=None,
                   help="communication step H [s] (default: the port's recommended, "
                        + ", ".join(f"{n} {port(n).recommended_step:g}" for n in PORTS) + ")")
    p.add_argument("--port", choices=PORTS, default=RECOMMENDED_PORT,
                   help="coupling port: kinematic (the absorber's drive <- the carriage's "
                        "motion; recommended, the default) or force (F_ext <- the carriage's "
                        "F_striker; docs/cosim.md)")
    p.add_argument("--ssp", default=None, metavar="OUT.ssp",
                   help="write the system (the port's FMUs, its connections, the scenario's "
                        "values as parameter sets, the step) as an SSP 1.0 package and stop")
    p.add_argument("--self-contained", action="store_true",
                   help="with --ssp: build the package's FMUs (the absorber, and the carriage "
                        "unless --partner) self-contained: each carries its own Python "
                        "runtime, numpy and numba, so that an SSP tool on a machine without "
                        "Python (OMSimulator, libcosim) runs the package; ~1 min per FMU to "
                        "build, a package of ~190 MB (FMUs given with --absorber-fmu, "
                        "--carriage-fmu or --partner go in as they are)")
    p.add_argument("--partner", default=None, metavar="X.fmu",
                   help="with --ssp: the absorber joined to this FMU (your system) instead of "
                        "the carriage; give the connections with --connect")
    p.add_argument("--connect", action="append", default=None, metavar="A.OUT=B.IN",
                   help="with --partner: one connection, e.g. partner.y=absorber.y_drive "
                        "(repeat)")
    p.add_argument("--from-ssp", default=None, metavar="X.ssp",
                   help="run an SSP package as it stands (nothing set) in --master, against "
                        "the monolithic ODE")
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
