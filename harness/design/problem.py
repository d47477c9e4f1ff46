"""What a design search searches: ``DesignProblem``.

A candidate x is one value per design parameter (eta, N, b1, b2, b3, k_lin, m, K_c: point's
--set names), within its bounds; its chain is the paper's with those values set, the fixed
settings (--set) and the derived ones:

    total mass fixed at M_c    ->  m = M_c / N          (the layer mass follows N)
    total length fixed at L_c  ->  a = L_c / N          (the cell length follows N)

The constraints, each a violation g(x) <= 0 (differential_evolution's form: a candidate with
any g > 0 is infeasible and never run; among infeasible ones the smaller violation wins):

    bistable       g = 4 b1 b3 / b2^2 - 1 + margin: F_L = b3 u^3 + b2 u^2 + b1 u has a snap
                   and a second stable point (b2^2 > 4 b1 b3 implies b2^2 > 3 b1 b3), and a
                   chain that passes ChainParameters.check_spring_law (else g = 1)
    snap force     g = |F_L(u0)| / F_max - 1: the largest force a layer transmits in
                   compression before it snaps (u0, where dF_L/du = 0 first), at most F_max
    stroke         g = |u2| / (a eps_max) - 1: the second stable point within the cell's
                   stroke, |eps2| <= eps_max
    total mass     g = (lo - N m) / lo and (N m - hi) / hi, where bounded to [lo, hi]
    total length   g = (lo - N a) / lo and (N a - hi) / hi, where bounded to [lo, hi]

The impacts: M/M0 = c_M (1 + U alpha), V/V0 = c_V (1 + U beta), alpha and beta uniform in
[-1, 1] (what ``point --uncertainty U`` draws around (c_M, c_V)), ``samples`` of them from the
search's seed (certify.uniform_scales); or an explicit sample (a CSV of mass_ratio,
velocity_ratio). Every candidate sees the same sample (common random numbers: two candidates
differ by their material, not by their luck).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..backends import CHAIN_PARAMETERS, chain_for, chain_with
from ..certify import uniform_scales

#: What a design may vary (a, the cell length, only scales strains: it is derived, or fixed).
DESIGNABLE = ("eta",) + tuple(n for n in CHAIN_PARAMETERS if n != "a")
#: The bistable constraint's margin: b2^2 at least (1 + margin) 4 b1 b3, so that a design
#: stays bistable under a small error in its coefficients.
BISTABLE_MARGIN = 1e-3


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    """A design search's question (module docstring). Ranges are (lo, hi) tuples; a fixed
    total mass or length is (value, value)."""

    parameters: tuple                      # design parameter names, in order
    bounds: tuple                          # ((lo, hi), ...) one per parameter
    scales: tuple                          # ((M/M0, V/V0), ...): the impacts every candidate sees
    measure: str = "cvar90"
    fixed: tuple = ()                      # ((name, value), ...) set on every candidate
    max_snap_force: float | None = None    # [N]
    max_strain: float | None = None        # |eps2| at most this
    total_mass: tuple | None = None        # [kg] (lo, hi); lo == hi: fixed, m = total / N
    total_length: tuple | None = None      # [m]  (lo, hi); lo == hi: fixed, a = total / N
    backend: str = "core"
    rtols: tuple = (1e-10, 1e-11, 1e-12, 1e-13, 1e-14)
    target: float = 1e-3
    reading: str | None = None
    distribution: dict = dataclasses.field(default_factory=dict)  # how the impacts were stated

    def __post_init__(self):
        from .measures import parse_measure
        parse_measure(self.measure)
        if not self.parameters:
            raise ValueError("no design parameter: give one or more --param NAME=LO:HI")
        for name, (lo, hi) in zip(self.parameters, self.bounds):
            if name not in DESIGNABLE:
                raise ValueError(f"--param {name} is invalid: a design varies "
                                 f"{', '.join(DESIGNABLE)}")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"--param {name}={lo!r}:{hi!r} is invalid: give finite bounds "
                                 "LO < HI")
        if len(set(self.parameters)) < len(self.parameters):
            raise ValueError("a design parameter is given twice: give each --param once")
        clash = set(self.parameters) & {n for n, _ in self.fixed}
        if clash:
            raise ValueError(f"{sorted(clash)[0]} is both a --param and a --set: give one")
        for what, rng, derived in (("total_mass", self.total_mass, "m"),
                                   ("total_length", self.total_length, "a")):
            if rng is None:
                continue
            if not (all(math.isfinite(v) and v > 0 for v in rng) and rng[0] <= rng[1]):
                raise ValueError(f"--{what.replace('_', '-')} {rng!r} is invalid: give a value "
                                 "> 0 or LO:HI with 0 < LO <= HI")
            if rng[0] == rng[1] and derived in set(self.parameters) | {n for n, _ in self.fixed}:
                raise ValueError(f"--{what.replace('_', '-')} {rng[0]:g} fixes {derived} = "
                                 f"{rng[0]:g} / N: {derived} cannot also be a --param or --set")
        for name, value in (("max_snap_force", self.max_snap_force),
                            ("max_strain", self.max_strain)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"--{name.replace('_', '-')} {value!r} is invalid: give a "
                                 "number > 0")
        if len(self.scales) < 2:
            raise ValueError("the impact distribution has fewer than 2 samples: give more")

    # -- a candidate's chain ------------------------------------------------------------
    @property
    def integrality(self) -> np.ndarray:
        """Which parameters are whole numbers (N), for differential_evolution."""
        return np.array([name == "N" for name in self.parameters])

    def settings_of(self, x) -> dict:
        """The --set values of candidate x: its parameters, the fixed ones, the derived m, a."""
        settings = dict(self.fixed)
        for name, value in zip(self.parameters, x):
            settings[name] = int(round(value)) if name == "N" else float(value)
        n = settings.get("N", chain_for(0.0, self.reading).n_layers)
        if self.total_mass and self.total_mass[0] == self.total_mass[1]:
            settings["m"] = self.total_mass[0] / n
        if self.total_length and self.total_length[0] == self.total_length[1]:
            settings["a"] = self.total_length[0] / n
        return settings

    def eta_and_chain_settings(self, x) -> tuple[float, dict]:
        """(eta, the chain's --set values) of candidate x: eta is point's own argument."""
        settings = self.settings_of(x)
        return float(settings.pop("eta", 0.0)), settings

    def chain_for_eta(self, eta: float):
        """The paper's chain (this problem's reading) with damping eta: M0, V0 come from it."""
        return chain_for(eta, self.reading)

    def chain_of(self, x):
        """The ChainParameters of candidate x (ValueError where it is not a valid chain)."""
        eta, settings = self.eta_and_chain_settings(x)
        base = chain_for(eta, self.reading)
        return chain_with(base, settings) if settings else base

    # -- its constraints -------------------------------------------------------------------
    @property
    def constraint_names(self) -> tuple:
        names = ["bistable"]
        if self.max_snap_force is not None:
            names.append("snap_force")
        if self.max_strain is not None:
            names.append("strain")
        for what, rng in (("total_mass", self.total_mass), ("total_length", self.total_length)):
            if rng is not None and rng[0] < rng[1]:
                names += [f"{what}_low", f"{what}_high"]
        return tuple(names)

    def violations(self, x) -> np.ndarray:
        """g(x), one per constraint_names (module docstring): all <= 0 where x is feasible."""
        settings = self.settings_of(x)
        b1, b2, b3 = (settings.get(k, getattr(chain_for(0.0, self.reading), f))
                      for k, f in (("b1", "b1_N_per_m"), ("b2", "b2_N_per_m2"),
                                   ("b3", "b3_N_per_m3")))
        g = [4.0 * b1 * b3 / (b2 * b2) - 1.0 + BISTABLE_MARGIN if b2 else 1.0]
        try:
            chain = self.chain_of(x)
        except ValueError:  # not bistable (or another invalid value): the other terms are moot
            return np.array([max(g[0], 1e-3)] + [1.0] * (len(self.constraint_names) - 1))
        if self.max_snap_force is not None:
            g.append(abs(float(chain.spring_force(chain.u0_m))) / self.max_snap_force - 1.0)
        if self.max_strain is not None:
            g.append(abs(chain.eps2) / self.max_strain - 1.0)
        for rng, total in ((self.total_mass, chain.n_layers * chain.m_kg),
                           (self.total_length, chain.n_layers * chain.a_m)):
            if rng is not None and rng[0] < rng[1]:
                g += [(rng[0] - total) / rng[0], (total - rng[1]) / rng[1]]
        return np.array(g, dtype=float)

    def feasible(self, x) -> bool:
        return bool(np.all(self.violations(x) <= 0.0))

    def describe(self, x) -> dict:
        """A candidate's chain for reports: its settings and the law's derived quantities."""
        chain = self.chain_of(x)
        return {"settings": self.settings_of(x), "snap_force_N": abs(float(
            chain.spring_force(chain.u0_m))), "eps0": chain.eps0, "eps2": chain.eps2,
            "locked_energy_per_layer_J": float(chain.spring_energy(chain.u2_m)),
            "total_mass_kg": chain.n_layers * chain.m_kg,
            "total_length_m": chain.n_layers * chain.a_m,
            "violations": dict(zip(self.constraint_names, self.violations(x).tolist()))}


def box_scales(mass_ratio: float, velocity_ratio: float, spread: float, samples: int,
               seed: int) -> tuple:
    """The impacts (M/M0, V/V0) = (c_M (1 + U alpha), c_V (1 + U beta)) of the module
    docstring: ``point --uncertainty U``'s distribution around (c_M, c_V), from ``seed``."""
    for name, value in (("--mass-ratio", mass_ratio), ("--velocity-ratio", velocity_ratio)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} {value!r} is invalid: give a ratio > 0")
    s = uniform_scales(spread, samples, seed)
    return tuple((mass_ratio * float(a), velocity_ratio * float(b)) for a, b in s)


def read_impacts(path) -> tuple:
    """An explicit impact sample: a CSV with columns mass_ratio, velocity_ratio."""
    import csv
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        out = tuple((float(r["mass_ratio"]), float(r["velocity_ratio"])) for r in rows)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"--impacts {path}: not a CSV of numbers with columns mass_ratio, "
                         f"velocity_ratio ({type(exc).__name__}: {exc})") from None
    bad = [p for p in out if not all(math.isfinite(v) and v > 0 for v in p)]
    if bad:
        raise ValueError(f"--impacts {path}: the impact {bad[0]!r} is invalid: ratios must be "
                         "numbers > 0")
    return out
