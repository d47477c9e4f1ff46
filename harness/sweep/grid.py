"""What a sweep accepts: its configuration (check_config) and its grid of cells (grid_cells,
step_exponents), each refused with a one-line ValueError naming the bad value before anything
runs or is written."""
from __future__ import annotations

import math
import sys

from bistable_absorber.simulation import RTOL_FLOOR

from .cell import PAPER_EXPONENTS, SWEEP_BACKENDS, CellConfig
from .store import _cell_key

#: Grid exponents a sweep accepts: |log10(M/M0)|, |log10(V/V0)| <= 4 (M from 19 mg to 1.9 t,
#: V from 0.36 mm/s to 36 km/s; the paper's grid spans -1..0.75), the ratios harness.backends
#: accepts. Far beyond, M and V overflow, or underflow to a zero velocity (KE ratio 0/0).
MAX_ABS_LOG10 = 4.0
#: The smallest rtol each backend honours. The core (and the FMU built on it) refuses rtol below
#: RTOL_FLOOR (bistable_absorber.simulation.validate_rtol); SciPy's solve_ivp (reference) and
#: harness/reference/ode45.py silently raise any rtol below 100 machine epsilons to that value,
#: so a ladder reaching below it would repeat one tolerance and look converged.
MIN_RTOL = {"core": RTOL_FLOOR, "fmu": RTOL_FLOOR, "reference": 100 * sys.float_info.epsilon,
            "ode45": 100 * sys.float_info.epsilon}


def check_config(config: CellConfig) -> None:
    """A one-line ValueError for a configuration no cell could run with."""
    if config.backend not in SWEEP_BACKENDS:
        raise ValueError(f"backend = {config.backend!r} is invalid: use one of {SWEEP_BACKENDS}")
    lo = MIN_RTOL[config.backend]
    try:
        rtols = [float(r) for r in config.rtols]
    except (TypeError, ValueError):
        raise ValueError(f"rtols = {config.rtols!r} is invalid: give numbers") from None
    text = ", ".join(f"{r:g}" for r in rtols) or "(none)"
    if not rtols or any(not (lo <= r < 1) for r in rtols):  # NaN fails too
        raise ValueError(f"rtols = {text} is invalid for backend {config.backend}: give one or "
                         f"more values in [{lo!r}, 1)")
    if any(b >= a for a, b in zip(rtols, rtols[1:])):
        raise ValueError(f"rtols = {text} is invalid: the ladder must be strictly decreasing "
                         "(loosest first)")
    if not (math.isfinite(config.eta) and config.eta >= 0):
        raise ValueError(f"eta = {config.eta!r} is invalid: must be a finite number >= 0 [N s/m]")
    if not (math.isfinite(config.target) and config.target > 0):
        raise ValueError(f"target = {config.target!r} is invalid: must be a finite number > 0")
    if not (isinstance(config.ensemble, int) and config.ensemble >= 0):
        raise ValueError(f"ensemble = {config.ensemble!r} is invalid: must be an integer >= 0")
    step = config.ensemble_step
    if config.ensemble and not (math.isfinite(step) and 0 < step * config.ensemble < 1):
        raise ValueError(f"ensemble_step = {step!r} is invalid: must be > 0 with ensemble * step "
                         f"< 1 (V * (1 + k*step) > 0 for |k| <= {config.ensemble})")
    if config.settle is not None and not (math.isfinite(config.settle) and 0 < config.settle < 1):
        raise ValueError(f"settle = {config.settle!r} is invalid: must be in (0, 1) (a fraction "
                         "of the target), or 0 for the whole ensemble everywhere")
    u = config.uncertainty  # (certify.local_distribution refuses the same, but cell by cell)
    if u and not (math.isfinite(u) and 0 < u < 1):
        raise ValueError(f"uncertainty = {u!r} is invalid: give a relative uncertainty in (0, 1), "
                         "e.g. 0.01 for +-1 %")
    if u and not (isinstance(config.samples, int) and config.samples >= 2):
        raise ValueError(f"samples = {config.samples!r} is invalid: give an integer >= 2")


def grid_cells(m_exponents, v_exponents) -> list[tuple]:
    """The cells (log10 M/M0, log10 V/V0) of a grid; a one-line ValueError for a bad exponent.
    A repeated value is taken once (it would compute, and write, the same cell twice)."""
    axes = []
    for name, values in (("log10_mass_ratios", m_exponents),
                         ("log10_velocity_ratios", v_exponents)):
        try:
            values = [float(x) for x in values]
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {values!r} is invalid: give numbers") from None
        if not values:
            raise ValueError(f"{name} is empty: give one or more values")
        for x in values:
            if not (abs(x) <= MAX_ABS_LOG10):  # NaN fails too
                raise ValueError(f"{name}: {x:g} is invalid: each value must be finite and "
                                 f"within +-{MAX_ABS_LOG10:g} (a ratio between "
                                 f"10^-{MAX_ABS_LOG10:g} and 10^{MAX_ABS_LOG10:g})")
        unique: dict = {}
        for x in values:
            unique.setdefault(_cell_key(x, 0)[0], x)
        axes.append(list(unique.values()))
    return [(lm, lv) for lm in axes[0] for lv in axes[1]]


#: The paper's range on both axes: 10^-1 .. 10^0.75 in 0.125-decade steps (PAPER_EXPONENTS).
PAPER_RANGE = (PAPER_EXPONENTS[0], PAPER_EXPONENTS[-1])
PAPER_STEP = 0.125
#: The finest --grid-step: 0.125 / 64 (897 points per axis).
MAX_REFINE = 64


def step_exponents(step: float) -> tuple:
    """The paper's range 10^-1 .. 10^0.75 in steps of ``step`` decades, which must divide the
    paper's 0.125 (0.0625, 0.03125, 0.125/3, ...): the grid then holds every paper point, with
    the same value (-1 + 0.125 j, bit for bit), and ``0.125 / step - 1`` points between two of
    them. A one-line ValueError otherwise."""
    try:
        step = float(step)
    except (TypeError, ValueError):
        raise ValueError(f"grid_step = {step!r} is invalid: give a number") from None
    k = round(PAPER_STEP / step) if math.isfinite(step) and step > 0 else 0
    if not (1 <= k <= MAX_REFINE and math.isclose(PAPER_STEP / k, step, rel_tol=1e-9)):
        raise ValueError(f"grid_step = {step!r} is invalid: give 0.125 / k for a whole k from 1 "
                         f"to {MAX_REFINE} (0.125, 0.0625, 0.03125, ...), so that the grid keeps "
                         "the paper's points")
    lo, hi = PAPER_RANGE
    n = round((hi - lo) / PAPER_STEP) * k
    # -1 + (0.125 i) / k: 0.125 i is exact, so a paper point (i = j k) is -1 + 0.125 j exactly
    return tuple(lo + (PAPER_STEP * i) / k for i in range(n + 1))


# ---------------------------------------------------------------------------------------------
