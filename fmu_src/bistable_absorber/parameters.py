"""The chain's parameters and the paper's derived nominal quantities (MODEL.md, eqs. 6-7).

All values are SI. The spring law of a layer is the paper's cubic fit

    F_L(u) = b3 u^3 + b2 u^2 + b1 u        (tension positive, u = stretch [m]; paper eq. 2)

or, for the linear control material, F(u) = k_lin u. The formulas live in equations.py (one
owner, compiled); the methods here call them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache

import numpy as np

from . import equations as _eq

#: The materials a scene can model.
MATERIALS = ("bistable", "linear")

#: The paper's rounded strains of its Fig. 1d (used only by ``eps_variant="paper"``).
PAPER_EPS0 = -0.13
PAPER_EPS2 = -0.46


@dataclass(frozen=True)
class ChainParameters:
    """Parameters of the discrete element chain (one typed structure; SI units).

    Attributes:
        b1_N_per_m: linear coefficient of F_L [N/m].
        b2_N_per_m2: quadratic coefficient of F_L [N/m^2].
        b3_N_per_m3: cubic coefficient of F_L [N/m^3].
        k_lin_N_per_m: stiffness of the linear control material [N/m]; default 1.77 b1.
        m_kg: layer mass [kg] (MODEL.md: 0.011 kg, from the paper's normalised damping).
        K_c_N_per_m1p5: Hertz contact constant [N/m^1.5] (|C1| of the paper).
        a_m: cell length [m] (only scales strains; MODEL.md: 10 mm).
        eta_Ns_per_m: intersite damping [N s/m] (0 undamped, 0.164 damped).
        n_layers: number of layers N.
        eps_variant: "exact" (roots of the fitted polynomial) or "paper" (eps0 = -0.13,
            eps2 = -0.46) for the derived nominal quantities V0, PE, M0.
        nominal_m_kg: the layer mass the nominal V0 = 2 a sqrt(b1/m) |eps0| is derived with
            [kg]; None (default): m_kg. The "mass-ratio" reading (READINGS) derives V0, M0
            with 0.011 kg and simulates 0.01132 kg layers.
    """

    b1_N_per_m: float = 2.257e4
    b2_N_per_m2: float = 1.187e7
    b3_N_per_m3: float = 1.524e9
    k_lin_N_per_m: float = field(default=float("nan"))
    m_kg: float = 0.011
    K_c_N_per_m1p5: float = 8.51e8
    a_m: float = 0.010
    eta_Ns_per_m: float = 0.0
    n_layers: int = 100
    eps_variant: str = "exact"
    nominal_m_kg: float | None = None

    def __post_init__(self):
        if math.isnan(self.k_lin_N_per_m):
            object.__setattr__(self, "k_lin_N_per_m", 1.77 * self.b1_N_per_m)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad value and the valid range."""
        positive = {
            "b1_N_per_m": self.b1_N_per_m,
            "b3_N_per_m3": self.b3_N_per_m3,
            "k_lin_N_per_m": self.k_lin_N_per_m,
            "m_kg": self.m_kg,
            "K_c_N_per_m1p5": self.K_c_N_per_m1p5,
            "a_m": self.a_m,
        }
        for name, value in positive.items():
            _check_finite(name, value)
            if value <= 0:
                raise ValueError(f"{name} = {value!r} is invalid: must be a finite number > 0")
        _check_finite("b2_N_per_m2", self.b2_N_per_m2)
        _check_finite("eta_Ns_per_m", self.eta_Ns_per_m)
        if self.eta_Ns_per_m < 0:
            raise ValueError(f"eta_Ns_per_m = {self.eta_Ns_per_m!r} is invalid: must be >= 0")
        if int(self.n_layers) != self.n_layers or self.n_layers < 2:
            raise ValueError(f"n_layers = {self.n_layers!r} is invalid: must be an integer >= 2")
        if self.nominal_m_kg is not None:
            _check_finite("nominal_m_kg", self.nominal_m_kg)
            if self.nominal_m_kg <= 0:
                raise ValueError(f"nominal_m_kg = {self.nominal_m_kg!r} is invalid: must be "
                                 "a finite number > 0, or None (use m_kg)")
        if self.eps_variant not in ("exact", "paper"):
            raise ValueError(f"eps_variant = {self.eps_variant!r} is invalid: use 'exact' or 'paper'")

    def with_(self, **changes) -> "ChainParameters":
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    # -- the spring law (the formulas are equations.py's, compiled) -------------------
    def spring_force(self, u, material: str = "bistable"):
        """F_L(u) [N] for the bistable fit (paper eq. 2), or k_lin u for the linear control
        (``equations.spring_force``); u [m] a number or an array."""
        return _eq.spring_force(u, _eq.parameter_vector(self, 0.0, material))

    def spring_energy(self, u, material: str = "bistable"):
        """Integral of F from 0 to u [J] (``equations.spring_energy``)."""
        return _eq.spring_energy(u, _eq.parameter_vector(self, 0.0, material))

    def contact_force(self, d):
        """Hertz contact force K_c [d]_+^{3/2} [N] at overlap d [m] (``equations.contact_force``)."""
        return _eq.contact_force(float(d), _eq.parameter_vector(self, 0.0, "bistable"))

    # -- derived quantities (MODEL.md) ---------------------------------------------
    # u0 and u2 are roots of polynomials (np.roots: an eigenvalue problem, ~0.1 ms); derived
    # quantities ask for them again and again, and an FMU builds new instances for every run
    # (fmi2Reset makes a new slave), so each is computed once per instance (cached_property
    # writes the instance's __dict__, which a frozen dataclass allows) from _real_roots, which
    # computes the roots of given coefficients once per process.
    @cached_property
    def u0_m(self) -> float:
        """Stretch where the stiffness K = dF_L/du vanishes first (onset of negative stiffness) [m]."""
        if self.eps_variant == "paper":
            return PAPER_EPS0 * self.a_m
        roots = _real_roots(3 * self.b3_N_per_m3, 2 * self.b2_N_per_m2, self.b1_N_per_m)
        if not roots:
            raise ValueError(self._not_bistable("its stiffness never vanishes"))
        return max(roots)

    @cached_property
    def u2_m(self) -> float:
        """Second stable point: the compressive zero of F_L beyond the snap [m]."""
        if self.eps_variant == "paper":
            return PAPER_EPS2 * self.a_m
        roots = _real_roots(self.b3_N_per_m3, self.b2_N_per_m2, self.b1_N_per_m)
        if not roots:
            raise ValueError(self._not_bistable("it has no second zero"))
        return min(roots)

    def check_spring_law(self) -> None:
        """ValueError naming b1, b2, b3 where F_L is not bistable (no snap, or no second stable
        point), where its second stable point lies at or beyond full compression (|strain| >=
        1: a layer would have to pass through its neighbour to reach it, and a run fails
        mid-step instead of before it starts), or where its derived scales are not numbers:
        V0 and T_s must be finite and > 0, M0 = 2 PE / V0^2 finite (negative where the snapped
        state lies below the unstretched one: a law that releases energy as it snaps, still
        bistable)."""
        self.u0_m, self.u2_m  # noqa: B018 -- each raises where its root is missing
        strain = self.second_stable_strain()
        if not abs(strain) < 1.0:
            raise ValueError(self._beyond_full_compression(strain))
        for name, positive in (("V0_m_per_s", True), ("T_s_s", True), ("M0_kg", False)):
            try:
                value = getattr(self, name)
            except (ArithmeticError, ValueError):
                value = math.nan
            if not (math.isfinite(value) and (value > 0 or not positive)):
                raise ValueError(self._not_bistable(
                    f"its derived {name} = {value!r} is not a finite number"
                    + (" > 0" if positive else "")))

    def second_stable_strain(self) -> float:
        """The strain u / a of F_L's second stable point: of its two nonzero zeros, the one
        farther from 0 (F_L = b3 u (u - r1)(u - r2), so there the stiffness is positive; the
        nearer one is the unstable top of the snap). From the fitted polynomial whatever
        eps_variant: the chain simulates the polynomial, the rounded eps2 only sets V0, M0."""
        roots = _real_roots(self.b3_N_per_m3, self.b2_N_per_m2, self.b1_N_per_m)
        if not roots:
            raise ValueError(self._not_bistable("it has no second zero"))
        return max(roots, key=abs) / self.a_m

    def _beyond_full_compression(self, strain: float) -> str:
        paper = ChainParameters().second_stable_strain()  # quoted as a law that is valid
        return (f"b1, b2, b3 = {self.b1_N_per_m!r}, {self.b2_N_per_m2!r}, {self.b3_N_per_m3!r} "
                f"give a spring law F_L whose second stable point lies at strain {strain:.3g} "
                f"(u = {strain * self.a_m:.3g} m, cell length a = {self.a_m!r} m): it must lie "
                "within full compression, |strain| < 1; lower b2 or raise b3 (or the cell "
                f"length a): the paper's law's lies at strain {paper:.3f}")

    def _not_bistable(self, why: str) -> str:
        return (f"b1, b2, b3 = {self.b1_N_per_m!r}, {self.b2_N_per_m2!r}, {self.b3_N_per_m3!r} "
                f"give a spring law F_L that is not bistable ({why}): it needs "
                "b2^2 > 3 b1 b3 (a snap) and b2^2 > 4 b1 b3 (a second stable point)")

    @property
    def eps0(self) -> float:
        return self.u0_m / self.a_m

    @property
    def eps2(self) -> float:
        return self.u2_m / self.a_m

    @property
    def c0_m_per_s(self) -> float:
        """Long-wavelength linear sound speed c0 = a sqrt(b1/m) [m/s]."""
        return self.a_m * math.sqrt(self.b1_N_per_m / self.m_kg)

    @property
    def V0_m_per_s(self) -> float:
        """Nominal impact velocity V0 = 2 c0 |eps0| (eq. 6), c0 with nominal_m_kg [m/s]."""
        m = self.m_kg if self.nominal_m_kg is None else self.nominal_m_kg
        return 2.0 * self.a_m * math.sqrt(self.b1_N_per_m / m) * abs(self.eps0)

    @property
    def PE_J(self) -> float:
        """Energy locked by snapping half the chain, (N/2) int_0^{u2} F_L du (eq. 7) [J]."""
        return 0.5 * self.n_layers * float(self.spring_energy(self.u2_m))

    @property
    def M0_kg(self) -> float:
        """Nominal impactor mass M0 = 2 PE / V0^2 [kg]."""
        return 2.0 * self.PE_J / self.V0_m_per_s ** 2

    @property
    def tau_l_s(self) -> float:
        """Linear transit time tau_l = N a / c0 = N sqrt(m/b1) [s]."""
        return self.n_layers * math.sqrt(self.m_kg / self.b1_N_per_m)

    @property
    def T_s_s(self) -> float:
        """The paper's simulated duration T_s = 1.2 tau_l [s]."""
        return 1.2 * self.tau_l_s

    @property
    def time_unit_s(self) -> float:
        """The paper's dimensionless time is tau = t / time_unit_s = t sqrt(b1/m)."""
        return math.sqrt(self.m_kg / self.b1_N_per_m)

    def derived(self) -> dict:
        """All derived quantities, for reports."""
        return {
            "u0_m": self.u0_m, "u2_m": self.u2_m, "eps0": self.eps0, "eps2": self.eps2,
            "c0_m_per_s": self.c0_m_per_s, "V0_m_per_s": self.V0_m_per_s, "PE_J": self.PE_J,
            "M0_kg": self.M0_kg, "tau_l_s": self.tau_l_s, "T_s_s": self.T_s_s,
            "eps_variant": self.eps_variant, "nominal_m_kg": self.nominal_m_kg,
        }


@lru_cache(maxsize=64)
def _real_roots(*coefficients: float) -> tuple:
    """The real roots of the polynomial with these coefficients (highest power first), as
    floats: np.roots, with roots whose imaginary part is below 1e-12 of their modulus taken
    as real."""
    return tuple(float(r.real) for r in np.roots(coefficients) if abs(r.imag) < 1e-12 * abs(r))


def _check_finite(name: str, value) -> None:
    try:
        ok = math.isfinite(float(value))
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is invalid: must be a finite number") from None
    if not ok:
        raise ValueError(f"{name} = {value!r} is invalid: must be a finite number")


#: The paper's undamped and damped chains (N = 100).
UNDAMPED = ChainParameters()
DAMPED = ChainParameters(eta_Ns_per_m=0.164)


#: Readings of the paper (docs/model.md, "Readings"): the parameter sets that differ in how
#: the paper's inconsistent numbers are resolved. Each is undamped; use .with_(eta_Ns_per_m=...).
#: "exact-roots" (default): V0, M0 from the fitted polynomial's exact roots, m = 0.011 kg.
#: "mass-ratio": honours the paper's mass ratios M/m = 1.5 at M/M0 = 10^-1 and 87 at 10^0.75
#:   (M0/m = 15.45): rounded eps0 = -0.13, eps2 = -0.46 give V0 = 3.7243 m/s, M0 = 0.17487 kg
#:   (with m = 0.011 kg), and the chain is simulated with m = 0.01132 kg.
READINGS = {
    "exact-roots": UNDAMPED,
    "mass-ratio": ChainParameters(eps_variant="paper", m_kg=0.01132, nominal_m_kg=0.011),
}
DEFAULT_READING = "exact-roots"


def reading(name: str = DEFAULT_READING, eta_Ns_per_m: float = 0.0) -> ChainParameters:
    """The named reading's chain with damping eta [N s/m]."""
    if name not in READINGS:
        raise ValueError(f"reading = {name!r} is invalid: use one of {sorted(READINGS)}")
    return READINGS[name].with_(eta_Ns_per_m=float(eta_Ns_per_m))
