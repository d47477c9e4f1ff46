"""The absorber's outputs of the chain's state: which exist (``declare``) and their values at a
communication point or before initialisation (``values_before_start``).

A module of the model folder, bundled beside the slave (resources/ in the FMU,
fmu_src/models/BistableAbsorber/ in the source tree) and loaded by it by content
(fmu_base.load_by_content).  Two kinds:

* the scalar outputs (SCALARS: KE_mid, KE_mid_max, the impactor, the contact, the energy
  terms, F_drive ...) are the core's: bistable_absorber.comm_step computes them, by group on
  the first read after a step, for the slave and the status shim's fast path alike;
* the per-layer arrays (KE[n], KE_max[n], strain[n]) are computed here (``value_at``), one
  dict of arrays per communication point (its keys ``ARRAYS``: x, the state at t; ke, the
  kinetic energy of each body; strain; ke_max).

The coupling ports' running maxima (contact_force_max) and solver_steps are the slave's.
"""

import numpy as np


#: the scalar outputs of the chain's state, in the FMU's variable order (the drive's last)
SCALARS = (
    ("KE_mid", "J", "kinetic energy of layer N/2 = {mid}"),
    ("KE_mid_max", "J", "running continuous-time maximum of KE_mid"),
    ("t_KE_mid_max", "s", "time of KE_mid_max"),
    ("KE_impactor", "J", "kinetic energy of the impactor"),
    ("y_impactor", "m", "impactor displacement (positive away from the wall)"),
    ("v_impactor", "m/s", "impactor velocity (negative toward the wall)"),
    ("contact_force", "N", "Hertz contact force K_c [d]_+^{{3/2}}"),
    ("contact_overlap", "m", "overlap d = y_N - y_impactor (contact if > 0)"),
    ("E_kinetic", "J", "kinetic energy of layers and impactor"),
    ("E_spring", "J", "energy stored in the layer springs"),
    ("E_contact", "J", "energy stored in the contact, 2/5 K_c d^{{5/2}}"),
    ("E_dissipated", "J", "energy dissipated by the dashpots"),
    ("W_external", "J", "work done on the impactor by F_ext (0 without the force port)"),
    ("energy_error", "1", "largest relative departure of the energy balance over the "
                          "integrator's completed steps"),
)
#: the drive's scalar outputs (declared by the slave with the kinematic port's variables)
DRIVE_SCALARS = ("F_drive", "dF_drive")


def declare(add_output, array_value, scalar, n, scene):
    """Register the outputs of the chain's state, in the FMU's variable order:
    ``add_output(name, unit, description, getter)``; a scalar's getter reads ``scalar(name)``,
    a per-layer one ``array_value(key)[i]`` (the values at the current communication point),
    as ``scene`` has them."""
    for name, unit, desc in SCALARS:
        add_output(name, unit, desc.format(mid=n // 2), lambda name=name: scalar(name))
    for name, (flag, key, unit, element, _) in ARRAYS.items():
        if scene[flag]:
            for i in range(n):
                add_output(f"{name}[{i + 1}]", unit, element.format(i=i + 1),
                           lambda i=i, key=key: array_value(key)[i])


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


def value_at(out, key, sim, t, a):
    """The per-layer array ``key`` (ARRAYS) at run time t, computed into the dict ``out`` of
    the arrays known at this communication point; a ChainSimulation ``sim`` whose last step
    ends at or after t, ``a`` the cell length in use."""
    if key in out:
        return out[key]
    if key == "ke_max":
        out["ke_max"] = np.array([sim.ke_max_until(t, b)[0] for b in range(sim.layout.n_layers)])
    elif key == "x":
        out["x"] = sim.state_at(t)
    else:
        x = value_at(out, "x", sim, t, a)
        if key == "ke":
            out["ke"] = sim.kinetic_energies(x)
        else:
            out["strain"] = sim.layout.strains(x, a)
    return out[key]


def scalar_names(scene):
    """The scalar outputs of the chain's state that ``scene``'s build has."""
    return tuple(name for name, _, _ in SCALARS) + (DRIVE_SCALARS if scene["drive_input"] else ())


def array_keys(scene):
    """The per-layer arrays' keys for ``scene`` (x and ke always: ke gives the others)."""
    return (("x", "ke") + (("strain",) if scene["strain_per_layer"] else ())
            + (("ke_max",) if scene["ke_max_per_layer"] else ()))


def keys(scene):
    """The keys of a saved state's output values for ``scene``: the arrays, then the scalars."""
    return array_keys(scene) + scalar_names(scene)


def shape(key, n, state_size):
    """The shape of the output value ``key`` (() for a number)."""
    return {"x": (state_size,), "ke": (n + 1,), "strain": (n,), "ke_max": (n,)}.get(key, ())


def values_before_start(n, state_size, M, V, drive=None):
    """The output values before initialisation, arrays by key and scalars by name: the
    instant of impact (the layers at rest, the impactor at y = 0 moving at -V); ``drive``: (F_ext, k_drive, c_drive, y_drive,
    v_drive, a_drive) with the kinematic port, else None."""
    x = np.zeros(state_size)
    x[2 * n + 1] = -V
    ke = np.zeros(n + 1)
    ke[n] = 0.5 * M * V ** 2
    f_drive, df_drive = (0.0, 0.0) if drive is None else drive_before_start(M, V, *drive)
    return {"x": x, "ke": ke, "strain": np.zeros(n), "ke_max": ke[:n],
            "KE_mid": ke[n // 2 - 1], "KE_mid_max": 0.0, "t_KE_mid_max": 0.0,
            "KE_impactor": ke[n], "y_impactor": 0.0, "v_impactor": x[2 * n + 1],
            "contact_force": 0.0, "contact_overlap": 0.0, "E_kinetic": ke[n], "E_spring": 0.0,
            "E_contact": 0.0, "E_dissipated": 0.0, "W_external": 0.0, "energy_error": 0.0,
            "F_drive": f_drive, "dF_drive": df_drive}


def drive_before_start(M, V, F_ext, k_drive, c_drive, y_drive, v_drive, a_drive):
    """(F_drive, dF_drive) before initialisation: the drive inputs against the impactor at
    the instant of impact (y = 0, v = -V, no contact), as the run will start."""
    dv = v_drive + V
    force = k_drive * y_drive + c_drive * dv
    a_impactor = (F_ext + force) / M
    return force, k_drive * dv + c_drive * (a_drive - a_impactor)
