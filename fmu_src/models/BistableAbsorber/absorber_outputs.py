"""The absorber's outputs of the chain's state: which exist (``declare``) and their values at a
communication point (``value_at``) or before initialisation (``values_before_start``).

A module of the model folder, bundled beside the slave (resources/ in the FMU,
fmu_src/models/BistableAbsorber/ in the source tree) and loaded by it by content
(fmu_base.load_by_content).  The outputs read one dict of values, each group of them computed
on the first fmi2Get after a step that needs it (BistableAbsorber._o, ``value_at``); its keys
(``keys``):

    x       the state at t (positions y_1..y_N, y_impactor, then the velocities)
    ke      kinetic energy of each body (layers 1..N, the impactor last)
    ke_mid_max, t_ke_mid_max   the running maximum of KE at layer N/2 and its time
    d, fc   the contact overlap and the Hertz force K_c [d]_+^{3/2}
    ek, es, ec, ed, ew, eerr   the energy terms and the balance error
    strain, ke_max, drive      per layer and the kinematic port's (F_drive, dF_drive), where
                               the scene has them

The coupling ports' other outputs (contact_force_max, and solver_steps) are the slave's:
they read its own state, not the chain's.
"""
import math

import numpy as np


def declare(add_output, value, n, scene):
    """Register the outputs of the chain's state, in the FMU's variable order:
    ``add_output(name, unit, description, getter)``, each getter reading ``value(key)`` (the
    values at the current communication point); the per-layer ones as ``scene`` has them."""
    outputs = [
        ("KE_mid", "J", f"kinetic energy of layer N/2 = {n // 2}", lambda: value("ke")[n // 2 - 1]),
        ("KE_mid_max", "J", "running continuous-time maximum of KE_mid", lambda: value("ke_mid_max")),
        ("t_KE_mid_max", "s", "time of KE_mid_max", lambda: value("t_ke_mid_max")),
        ("KE_impactor", "J", "kinetic energy of the impactor", lambda: value("ke")[n]),
        ("y_impactor", "m", "impactor displacement (positive away from the wall)", lambda: value("x")[n]),
        ("v_impactor", "m/s", "impactor velocity (negative toward the wall)", lambda: value("x")[2 * n + 1]),
        ("contact_force", "N", "Hertz contact force K_c [d]_+^{3/2}", lambda: value("fc")),
        ("contact_overlap", "m", "overlap d = y_N - y_impactor (contact if > 0)", lambda: value("d")),
        ("E_kinetic", "J", "kinetic energy of layers and impactor", lambda: value("ek")),
        ("E_spring", "J", "energy stored in the layer springs", lambda: value("es")),
        ("E_contact", "J", "energy stored in the contact, 2/5 K_c d^{5/2}", lambda: value("ec")),
        ("E_dissipated", "J", "energy dissipated by the dashpots", lambda: value("ed")),
        ("W_external", "J", "work done on the impactor by F_ext (0 without the force port)",
         lambda: value("ew")),
        ("energy_error", "1", "largest relative departure of the energy balance over the "
                              "integrator's completed steps", lambda: value("eerr")),
    ]
    for name, unit, desc, fn in outputs:
        add_output(name, unit, desc, fn)
    for name, (flag, key, unit, element, _) in ARRAYS.items():
        if scene[flag]:
            for i in range(n):
                add_output(f"{name}[{i + 1}]", unit, element.format(i=i + 1),
                           lambda i=i, key=key: value(key)[i])


#: The per-layer outputs, in the FMU's variable order: name -> (the scene's flag, the value's
#: key, unit, the description of element i (FMI 2.0: one variable name[i] each, i = 1..N), the
#: description of the whole (FMI 3.0: one Float64 array of dimension N, element i at index
#: i - 1, layer 1 at the wall first: fmu3_base.py)).  One table for both versions.
ARRAYS = {
    "KE": ("ke_per_layer", "ke", "J", "kinetic energy of layer {i} (1 = at the wall)",
           "kinetic energy of each layer, layer 1 (at the wall) first"),
    "KE_max": ("ke_max_per_layer", "ke_max", "J", "running maximum of KE[{i}]",
               "running continuous-time maximum of KE, per layer"),
    "strain": ("strain_per_layer", "strain", "1", "strain u_{i} / a of spring {i}",
               "strain u_n / a of each spring, spring 1 (at the wall) first"),
}


#: the values each group computes together (one group per key that needs its own work)
GROUPS = {"x": ("x",), "ke": ("ke",), "mid": ("ke_mid_max", "t_ke_mid_max"), "contact": ("d", "fc"),
          "energies": ("ek", "es", "ec", "ed", "ew"), "eerr": ("eerr",), "strain": ("strain",),
          "ke_max": ("ke_max",), "drive": ("drive",)}
GROUP_OF = {k: g for g, ks in GROUPS.items() for k in ks}


def value_at(out, key, sim, t, t_start, K_c, a):
    """The output value ``key`` at run time t, computed with the values of its group into the
    dict ``out`` (the values known so far at this communication point: a master that reads two
    outputs pays for those two); a ChainSimulation ``sim`` whose last step ends at or after t,
    ``t_start`` the FMU time of t = 0, ``K_c``, ``a`` the contact constant and cell length in
    use."""
    if key in out:
        return out[key]
    group = GROUP_OF[key]
    if group == "mid":
        ke_mid_max, t_mid_max = sim.ke_max_until(t, sim.mid_body)
        out.update(ke_mid_max=ke_mid_max, t_ke_mid_max=t_mid_max + t_start)
    elif group == "eerr":
        out["eerr"] = sim.energy_error_max
    elif group == "ke_max":
        out["ke_max"] = np.array([sim.ke_max_until(t, b)[0] for b in range(sim.layout.n_layers)])
    elif group == "drive":
        x = None if t >= sim.t else value_at(out, "x", sim, t, t_start, K_c, a)
        out["drive"] = sim.drive_force(x)
    elif group == "x":
        out["x"] = sim.state_at(t)
    else:
        x = value_at(out, "x", sim, t, t_start, K_c, a)
        if group == "ke":
            out["ke"] = sim.kinetic_energies(x)
        elif group == "strain":
            out["strain"] = sim.layout.strains(x, a)
        elif group == "contact":
            d = float(sim.layout.overlap(x))
            with np.errstate(over="ignore"):  # a run gone wild (rtol 0.5) reads inf, no raise
                fc = float(K_c * np.float64(d) ** 1.5) if d > 0 else 0.0
            out.update(d=d, fc=fc)
        else:
            e = sim.energies(x)
            out.update(ek=e["kinetic"], es=e["spring"], ec=e["contact"], ed=e["dissipated"],
                       ew=e["external_work"])
    return out[key]


def keys(scene):
    """The keys of the output values for ``scene``."""
    return (("x", "ke", "ke_mid_max", "t_ke_mid_max", "d", "fc", "ek", "es", "ec", "ed", "ew",
             "eerr") + (("strain",) if scene["strain_per_layer"] else ())
            + (("ke_max",) if scene["ke_max_per_layer"] else ())
            + (("drive",) if scene["drive_input"] else ()))


def shape(key, n, state_size):
    """The shape of the output value ``key`` (() for a number)."""
    return {"x": (state_size,), "ke": (n + 1,), "strain": (n,), "ke_max": (n,),
            "drive": (2,)}.get(key, ())


def values_unknown(n, state_size, scene):
    """NaN for every value: the outputs at a communication point that a failed step left no
    way to compute (they were not read before it; the integrator has moved on)."""
    return {k: np.full(shape(k, n, state_size), np.nan) if shape(k, n, state_size) else math.nan
            for k in keys(scene)}


def values_before_start(n, state_size, M, V, drive=None):
    """The output values before initialisation: the instant of impact (the layers at rest,
    the impactor at y = 0 moving at -V); ``drive``: (F_ext, k_drive, c_drive, y_drive,
    v_drive, a_drive) with the kinematic port, else None."""
    x = np.zeros(state_size)
    x[2 * n + 1] = -V
    ke = np.zeros(n + 1)
    ke[n] = 0.5 * M * V ** 2
    return {"x": x, "ke": ke, "ke_mid_max": 0.0, "t_ke_mid_max": 0.0, "d": 0.0, "fc": 0.0,
            "ek": ke[n], "es": 0.0, "ec": 0.0, "ed": 0.0, "ew": 0.0, "eerr": 0.0,
            "strain": np.zeros(n), "ke_max": ke[:n],
            "drive": (0.0, 0.0) if drive is None else drive_before_start(M, V, *drive)}


def drive_before_start(M, V, F_ext, k_drive, c_drive, y_drive, v_drive, a_drive):
    """(F_drive, dF_drive) before initialisation: the drive inputs against the impactor at
    the instant of impact (y = 0, v = -V, no contact), as the run will start."""
    dv = v_drive + V
    force = k_drive * y_drive + c_drive * dv
    a_impactor = (F_ext + force) / M
    return force, k_drive * dv + c_drive * (a_drive - a_impactor)
