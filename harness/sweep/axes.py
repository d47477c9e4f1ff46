"""Sweep axes beyond the (M, V) plane: ``sweep --axis NAME=LIST`` over any chain parameter.

    python -m harness sweep --axis eta=0,0.164 --axis N=50,100 --axis b2=lin:1.15e7:1.25e7:3 \\
        --mass-ratio 1 --velocity-ratio 1 --out out/sweep_axes

NAME is a parameter of the chain the FMU has (eta, N, b1, b2, b3, k_lin, m, K_c, a: point's
--set names, backends.CHAIN_PARAMETERS, plus the damping eta) or one of the impact's ratios
mass_ratio, velocity_ratio (M/M0, V/V0, in place of --grid's log10 axes). LIST is

    v1,v2,...          explicit values
    lin:START:STOP:K   K values evenly spaced from START to STOP (numpy.linspace)
    log:START:STOP:K   K values evenly spaced in log10 from START to STOP, both > 0
                       (10 ** numpy.linspace(log10 START, log10 STOP, K))

Every combination of the axes' values is one point; the (M, V) ratios come from --axis
mass_ratio / velocity_ratio, --mass-ratio / --velocity-ratio (one value), or --grid as today.
A point is the cell (log10 M/M0, log10 V/V0, v_1, ..., v_k) with v_i the value of the i-th
chain axis (CellConfig.axes, in the order given); the chain is the paper's with those values
set (backends.chain_with: M0, V0 stay the paper's, so every point is the same impact in kg and
m/s). Every value is checked before anything runs (check_points): a law that is not bistable,
or a run the core would refuse (a layer mass out of scale with the impactor, ...), is one
ValueError naming the point's values.

Each row can be run again alone, bit for bit: point_argv(row, axes) is its ``point`` command
(the row's backend, ratios, eta, final tolerance and --set values, with --no-check).
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from ..backends import (CHAIN_PARAMETERS, MASS_RATIO_RANGE, VELOCITY_RATIO_RANGE, chain_for,
                        chain_with)

#: The impact's axes (ratios to the paper's M0, V0) and the chain's: what --axis takes.
IMPACT_AXES = ("mass_ratio", "velocity_ratio")
CHAIN_AXES = ("eta",) + tuple(CHAIN_PARAMETERS)
AXIS_NAMES = IMPACT_AXES + CHAIN_AXES
#: Every row's chain, one column each (the FMU's names): the values the point ran with.
PARAMETER_COLUMNS = tuple(CHAIN_PARAMETERS)
#: The most points one sweep takes (a typo in a range should not queue a billion cells).
MAX_POINTS = 1_000_000
_RANGE_KINDS = ("lin", "log")


def parse_values(name: str, text: str) -> tuple:
    """An axis's LIST (module docstring) as a tuple of floats; ValueError naming the bad part."""
    text = text.strip()
    kind, _, rest = text.partition(":")
    if kind in _RANGE_KINDS:
        parts = rest.split(":")
        try:
            start, stop, count = float(parts[0]), float(parts[1]), parts[2]
            if len(parts) != 3 or not count.isdigit():
                raise ValueError
            count = int(count)
        except (ValueError, IndexError):
            raise ValueError(f"--axis {name}={text} is invalid: a range is {kind}:START:STOP:K "
                             "with numbers START, STOP and a whole number K >= 1, e.g. "
                             f"{name}={kind}:1e6:1e8:5") from None
        if count < 1 or not (math.isfinite(start) and math.isfinite(stop)):
            raise ValueError(f"--axis {name}={text} is invalid: START and STOP must be finite "
                             "and K >= 1")
        if kind == "log":
            if start <= 0 or stop <= 0:
                raise ValueError(f"--axis {name}={text} is invalid: a log range needs START "
                                 "and STOP > 0 (use lin:START:STOP:K for values <= 0)")
            values = 10.0 ** np.linspace(math.log10(start), math.log10(stop), count)
        else:
            values = np.linspace(start, stop, count)
        return tuple(float(v) for v in values)
    try:
        values = tuple(float(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError:
        values = ()
    if not values or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--axis {name}={text} is invalid: give finite numbers separated by "
                         f"commas ({name}=1,2,3) or a range lin:START:STOP:K or "
                         "log:START:STOP:K")
    return values


def parse_axis(spec: str) -> tuple[str, tuple]:
    """"NAME=LIST" as (NAME, values); repeated values are taken once, in their first place;
    N's values must be whole numbers (returned as int)."""
    name, sep, text = str(spec).partition("=")
    name = name.strip()
    if not sep or name not in AXIS_NAMES:
        raise ValueError(f"--axis {spec!r} is invalid: give NAME=LIST with NAME one of "
                         f"{', '.join(AXIS_NAMES)} (e.g. --axis b2=1.15e7,1.25e7)")
    values = tuple(dict.fromkeys(parse_values(name, text)))
    if name == "N":
        bad = [v for v in values if not float(v).is_integer()]
        if bad:
            raise ValueError(f"--axis N: {bad[0]!r} is invalid: the number of layers must be a "
                             "whole number >= 2")
        values = tuple(int(v) for v in values)
    return name, values


def point_settings(axes: tuple, values: tuple, eta: float) -> tuple[float, dict]:
    """(eta, {FMU name: value}) of one point: its chain axes' values; eta the point's own where
    it is an axis, else the sweep's."""
    settings = dict(zip(axes, values))
    return float(settings.pop("eta", eta)), settings


def chain_columns(eta: float, settings: dict, reading: str | None) -> dict:
    """The row's PARAMETER_COLUMNS: the chain the point runs (backends.chain_with)."""
    base = chain_for(eta, reading)
    chain = chain_with(base, settings) if settings else base
    return {"N": chain.n_layers, "b1": chain.b1_N_per_m, "b2": chain.b2_N_per_m2,
            "b3": chain.b3_N_per_m3, "k_lin": chain.k_lin_N_per_m, "m": chain.m_kg,
            "K_c": chain.K_c_N_per_m1p5, "a": chain.a_m}


def axis_cells(plane: list, axis_values) -> list[tuple]:
    """The cells (log10 M/M0, log10 V/V0, v_1, ..., v_k): every (M, V) cell of ``plane``
    with every combination of the chain axes' values (the first axis slowest)."""
    combos = list(itertools.product(*axis_values)) if axis_values else [()]
    n = len(plane) * len(combos)
    if n > MAX_POINTS:
        raise ValueError(f"the axes give {n:,} points, more than {MAX_POINTS:,}: sweep fewer "
                         "values")
    return [tuple(c) + tuple(v) for c in plane for v in combos]


def check_points(cells: list, axes: tuple, eta: float, reading: str | None) -> None:
    """Refuse, before a sweep starts, a point no run could take: a chain that is not valid or
    not bistable (backends.chain_with, ChainParameters.check_spring_law), M or V outside what
    a point accepts, or a run the core refuses (bistable_absorber.validation: the impactor
    out of scale with the layers). One ValueError naming the point's values."""
    from bistable_absorber.validation import validate_impact, validate_scales
    chains: dict = {}
    for cell in cells:
        values = cell[2:]
        if values not in chains:
            point_eta, settings = point_settings(axes, values, eta)
            try:
                if not (math.isfinite(point_eta) and point_eta >= 0):
                    raise ValueError(f"eta = {point_eta!r} is invalid: must be a finite number "
                                     ">= 0 [N s/m]")
                base = chain_for(point_eta, reading)
                chains[values] = (base, chain_with(base, settings) if settings else base)
            except ValueError as exc:
                raise ValueError(f"the sweep point {_describe(axes, values)} is refused: {exc}"
                                 ) from None
        base, chain = chains[values]
        for what, ratio, (lo, hi) in (("mass_ratio", 10.0 ** cell[0], MASS_RATIO_RANGE),
                                      ("velocity_ratio", 10.0 ** cell[1], VELOCITY_RATIO_RANGE)):
            if not lo <= ratio <= hi:
                raise ValueError(f"--axis {what}: {ratio:g} is invalid: it must be in "
                                 f"[{lo:g}, {hi:g}]")
        M, V = 10.0 ** cell[0] * base.M0_kg, 10.0 ** cell[1] * base.V0_m_per_s
        try:
            validate_impact(M, V)
            validate_scales(chain, M, None, chain.T_s_s)
        except ValueError as exc:
            raise ValueError(f"the sweep point M/M0 = {10.0 ** cell[0]:g}, V/V0 = "
                             f"{10.0 ** cell[1]:g}, {_describe(axes, values)} is refused: {exc}"
                             ) from None


def _describe(axes: tuple, values: tuple) -> str:
    return ", ".join(f"{a} = {v!r}" for a, v in zip(axes, values)) or "(the paper's chain)"


def point_argv(row: dict, axes: tuple = ()) -> list[str]:
    """The ``python -m harness point`` arguments that run a sweep row again alone: its backend,
    reading, ratios, eta and final tolerance, the chain axes' values (--set), once (--no-check):
    the row's KE ratio, bit for bit."""
    argv = ["point", "--backend", row["backend"], "--reading", row["reading"],
            "--mass-ratio", repr(float(row["mass_ratio"])),
            "--velocity-ratio", repr(float(row["velocity_ratio"])),
            "--eta", repr(float(row["eta"])), "--rtol", repr(float(row["rtol"])), "--no-check"]
    for name in axes:
        if name != "eta":
            value = int(row[name]) if name == "N" else float(row[name])
            argv += ["--set", f"{name}={value!r}"]
    return argv
