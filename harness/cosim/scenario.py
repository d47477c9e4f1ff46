"""The co-simulation example's parameters, in one place: ``Scenario``."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Scenario:
    """A drop-tower carriage on a suspension hitting the bistable absorber (SI units).

    Defaults: striker M = 0.05 kg and carriage Mc = 0.15 kg (together 1.07 M0), both moving
    at 1.5 V0 toward the wall at t = 0; suspension k_s = 2e4 N/m (natural frequency of the
    striker-carriage pair sqrt(k_s (1/M + 1/Mc)) = 730 rad/s = 116 Hz, about 40x below the
    contact's ~3e4 rad/s), c_s = 4 N s/m (damping ratio 0.07); run for the paper's
    T_s = 1.2 tau_l. These were chosen so that both compared quantities are well conditioned:
    the peak contact force (a second impact, driven by the carriage, at t = 4.5 ms) and the
    transmitted wave's max KE at layer N/2 move by <= 2e-4 for a 1e-3 change of k_s and by
    ~2e-6 for a 1e-6 change of V. (At V = V0 the bistable chain locks the energy and
    KE_{N/2} ~ 2e-3 of the input changes by tens of percent for a 1e-3 change of k_s: a
    chaotic quantity no coupling can be validated on.)"""
    n_layers: int = 100
    material: str = "bistable"
    eta: float = 0.0                # intersite damping [N s/m]
    M: float = 0.05                 # striker (the absorber's impactor) [kg]
    Mc: float = 0.15                # carriage [kg]
    V: float = float("nan")         # initial speed toward the wall [m/s]; nan: 1.5 V0
    k_s: float = 2.0e4              # suspension stiffness [N/m]
    c_s: float = 4.0                # suspension damping [N s/m]
    g: float = 9.81                 # gravity [m/s^2]
    t_stop: float = float("nan")    # end [s]; nan: T_s of the chain
    rtol: float = 1e-12             # the absorber FMU's integrator tolerance

    def __post_init__(self):
        chain = self.chain()
        if math.isnan(self.V):
            object.__setattr__(self, "V", 1.5 * chain.V0_m_per_s)
        if math.isnan(self.t_stop):
            object.__setattr__(self, "t_stop", chain.T_s_s)
        for name in ("M", "Mc", "k_s", "t_stop"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is invalid: must be a finite number > 0")
        for name in ("V", "c_s", "g", "eta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r} is invalid: must be a finite number >= 0")
        if self.material not in ("bistable", "linear"):
            raise ValueError(f"material = {self.material!r} is invalid: use 'bistable' or 'linear'")

    def chain(self):
        from bistable_absorber import UNDAMPED
        return UNDAMPED.with_(n_layers=int(self.n_layers), eta_Ns_per_m=float(self.eta))

    def with_(self, **kw) -> "Scenario":
        return replace(self, **kw)

    @property
    def suspension_omega(self) -> float:
        """Natural frequency of striker and carriage on the suspension alone [rad/s]."""
        return math.sqrt(self.k_s * (1.0 / self.M + 1.0 / self.Mc))

