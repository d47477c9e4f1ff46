"""Command-line entry points of the harness: small commands over one function each.

Each command module below defines ``register(subparsers)``, which adds its sub-command and
sets ``func`` to the function that runs it.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

#: Modules of harness/ that contribute sub-commands (besides `point`, defined here).
COMMAND_MODULES = ("sweep", "figures", "table", "bench", "sensitivity", "startup", "cosim",
                   "precision_floor")


def _cmd_point(args) -> int:
    from .backends import point
    res = point(args.mass_ratio, args.velocity_ratio, eta=args.eta, backend=args.backend,
                rtol=args.rtol, fmu_path=args.fmu)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"M/M0 = {res['mass_ratio']:g}, V/V0 = {res['velocity_ratio']:g}  "
              f"(M = {res['M']:.6g} kg, V = {res['V']:.6g} m/s, eta = {res['eta']:g} N s/m)\n"
              f"  max KE at layer N/2: bistable {res['ke_mid_max_bistable']:.6e} J, "
              f"linear {res['ke_mid_max_linear']:.6e} J\n"
              f"  KE ratio (linear / bistable) = {res['ke_ratio']:.6g}\n"
              f"  backend {res['backend']}, rtol {res['rtol']:g}, energy-balance error "
              f"{res['energy_error']:.2e}, wall {res['wall_s']:.3f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .backends import BACKENDS, DEFAULT_BACKEND
    ap = argparse.ArgumentParser(prog="python -m harness", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("point", help="one impact condition, both materials: the KE ratio")
    p.add_argument("--mass-ratio", type=float, default=1.0, help="M / M0 (default 1)")
    p.add_argument("--velocity-ratio", type=float, default=1.0, help="V / V0 (default 1)")
    p.add_argument("--eta", type=float, default=0.0, help="intersite damping [N s/m] (paper: 0 or 0.164)")
    p.add_argument("--backend", choices=BACKENDS, default=DEFAULT_BACKEND)
    p.add_argument("--rtol", type=float, default=None, help="relative tolerance (default: the backend's)")
    p.add_argument("--fmu", default=None, help="FMU to use with --backend fmu (default dist/BistableAbsorber.fmu)")
    p.add_argument("--json", action="store_true", help="print one JSON line")
    p.set_defaults(func=_cmd_point)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"harness.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"harness.{name}":
                continue  # that command is not part of this checkout
            raise
        module.register(sub)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
