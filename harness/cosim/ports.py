"""The two coupling ports of the drop-tower example: what each FMU is built with, its start
values and the connections. One owner of the wiring recipe (docs/cosim.md, "Wiring"): both
masters (``master.CoSimulation`` on fmpy, ``libcosim_master`` on libcosim) take it from here.

* ``force``: the carriage holds the suspension and outputs the force on the striker,
  F_striker = k_s (y_c - y_s) + c_s (v_c - v_s) - M g, which depends directly on its inputs
  y_striker, v_striker (the absorber's motion): absorber built with ``force_input``, carriage
  with the force port (the default).
* ``kinematic``: the suspension (k_drive = k_s, c_drive = c_s) is inside the absorber, built
  with ``drive_input``; the carriage (port "kinematic") outputs its motion y, v, a, which the
  absorber extrapolates over the step, and takes the drive's force F_drive and its rate
  dF_drive, which it extrapolates linearly. No output depends directly on an input, so every
  master gets the same result; F_ext = -M g (the striker's weight) is a constant start value.
"""
from __future__ import annotations

from dataclasses import dataclass

from .scenario import Scenario

PORTS = ("force", "kinematic")
DEFAULT_PORT = "force"
#: the port docs/cosim.md recommends (and ``harness cosim`` and its SSP package use by default)
RECOMMENDED_PORT = "kinematic"


@dataclass(frozen=True)
class Port:
    """A coupling port. ``connections``: ((from FMU, output), (to FMU, input)) pairs, FMUs
    named "absorber" and "carriage"; ``absorber_build`` / ``carriage_build``: their
    harness.fmu.build.build options; ``force``: the (FMU, output) of the interface force (for
    divergence and step control); ``marker``: an (absorber input, carriage variable) pair
    that tells a built FMU pair of this port; ``recommended_step``: the largest communication
    step [s] from which on both compared errors stay below 1e-3 in the project's master
    (docs/cosim.md, measured by ``cosim --sweep-ports``)."""
    name: str
    connections: tuple
    absorber_build: dict
    carriage_build: dict
    force: tuple
    marker: tuple
    recommended_step: float

    def absorber_start(self, sc: Scenario) -> dict:
        reals = {"M": sc.M, "V": sc.V, "eta": sc.eta}
        if self.name == "force":
            return {**reals, "F_ext": 0.0}
        return {**reals, "F_ext": -sc.M * sc.g, "k_drive": sc.k_s, "c_drive": sc.c_s,
                "y_drive": 0.0, "v_drive": -sc.V, "a_drive": -sc.g}

    def absorber_values(self, sc: Scenario) -> dict:
        """absorber_start with the integrator's tolerance as the parameter ``tolerance``: what
        a master that gives fmi2SetupExperiment no tolerance (libcosim, an SSP package) sets."""
        return {**self.absorber_start(sc), "tolerance": sc.rtol}

    def carriage_start(self, sc: Scenario, max_step: float = 0.0) -> dict:
        reals = {"Mc": sc.Mc, "g": sc.g, "V": sc.V, "max_step_size": max_step}
        if self.name == "force":
            return {**reals, "k_s": sc.k_s, "c_s": sc.c_s, "M_striker": sc.M,
                    "y_striker": 0.0, "v_striker": -sc.V}
        return {**reals, "F_drive": 0.0, "dF_drive": 0.0}

    @staticmethod
    def absorber_integers(sc: Scenario) -> dict:
        return {"material": 0 if sc.material == "bistable" else 1}


FORCE = Port(
    "force",
    connections=((("carriage", "F_striker"), ("absorber", "F_ext")),
                 (("absorber", "y_impactor"), ("carriage", "y_striker")),
                 (("absorber", "v_impactor"), ("carriage", "v_striker"))),
    absorber_build={"force_input": True}, carriage_build={},
    force=("carriage", "F_striker"), marker=("F_ext", "F_striker"), recommended_step=5e-6)

KINEMATIC = Port(
    "kinematic",
    connections=((("carriage", "y_carriage"), ("absorber", "y_drive")),
                 (("carriage", "v_carriage"), ("absorber", "v_drive")),
                 (("carriage", "a_carriage"), ("absorber", "a_drive")),
                 (("absorber", "F_drive"), ("carriage", "F_drive")),
                 (("absorber", "dF_drive"), ("carriage", "dF_drive"))),
    absorber_build={"drive_input": True}, carriage_build={"port": "kinematic"},
    force=("absorber", "F_drive"), marker=("y_drive", "a_carriage"), recommended_step=1e-4)

BY_NAME = {"force": FORCE, "kinematic": KINEMATIC}


def port(name: str) -> Port:
    if name not in BY_NAME:
        raise ValueError(f"port = {name!r} is invalid: use one of {', '.join(PORTS)}")
    return BY_NAME[name]


def port_of(absorber_vars, carriage_vars) -> Port:
    """The port a built absorber/carriage pair has (their variable names); ValueError if the
    two do not form one."""
    for p in (KINEMATIC, FORCE):
        if p.marker[0] in absorber_vars and p.marker[1] in carriage_vars:
            return p
    raise ValueError("the absorber and carriage FMUs do not form a coupling port: build the "
                     "absorber with force_input=True and the default carriage (force port), or "
                     "the absorber with drive_input=True and the carriage with port='kinematic'")
