"""The continuous-time maximum of the Hertz contact force, tracked step by step.

A master sees the absorber only at communication points, and a contact pulse lasts ~0.1 ms:
sampled at 1e-5 s its peak is off by up to ~1 %. ``ContactPeak`` is an ``on_step`` callback
for ``ChainSimulation.advance_to``: after every accepted internal step it finds the largest
overlap d = y_N - y_{N+1} on the step's 7th-order dense output (the same interpolant the
integrator's outputs come from), so the running maximum K_c d_max^{3/2} does not depend on
the communication step. Steps never cross a contact change (the integrator ends them at the
crossing), so a step either has d >= 0 throughout or no contact at all; the force grows with
d, so its maximum is at the largest d.
"""
from __future__ import annotations

import numpy as np

from .comm_step import contact_peak_step
from .dop853_state import Integrator


class ContactPeak:
    """Running maximum of the contact force [N] and its time [s] (``value``, ``time``).

    Use: ``peak = ContactPeak(); sim.advance_to(t, on_step=peak)``. ``state()`` /
    ``restore()`` give its two numbers for a saved FMU state."""

    __slots__ = ("value", "time")

    def __init__(self, value: float = 0.0, time: float = 0.0):
        self.value, self.time = float(value), float(time)

    def __call__(self, sim) -> None:
        peak = np.array([self.value, self.time])
        ig, p, n, _, _, _ = sim.compiled_arguments()
        contact_peak_step(Integrator(*ig), p, n, peak)  # the FMU's rule (comm_step)
        self.value, self.time = float(peak[0]), float(peak[1])

    def state(self) -> tuple[float, float]:
        return self.value, self.time

    def restore(self, state) -> None:
        self.value, self.time = float(state[0]), float(state[1])
