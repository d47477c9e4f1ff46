"""The state vector's layout: the one place that knows where each quantity lives.

For a chain of n layers the state x has length 2n + 4 (bodies 0..n-1 are layers 1..N counted
from the wall, body n is the impactor):

    x[0:n]          y_1 .. y_N        layer displacements [m]
    x[n]            y_{N+1}           impactor displacement [m]
    x[n+1:2n+1]     y'_1 .. y'_N      layer velocities [m/s]
    x[2n+1]         y'_{N+1}          impactor velocity [m/s]
    x[2n+2]         D                 energy dissipated by the dashpots [J]
    x[2n+3]         W                 work done on the impactor by an external force [J]

With the drive port (``StateLayout(n, drive=True)``, size 2n + 6) two more components follow:

    x[2n+4]         y_d               position of the driving body [m] (prescribed)
    x[2n+5]         v_d               its velocity [m/s]; y_d' = v_d, v_d' = a_d (held)

They are not bodies of the chain: the drive is a given motion (extrapolated over a step from
the partner's position, velocity and acceleration), joined to the impactor by a spring and a
damper (equations.drive_force). The default layout (no drive) is unchanged.

The compiled code (equations.py, dop853.py) uses the small index functions below (inlined by
numba); Python code uses ``StateLayout(n)``, whose slices are built from the same functions.
"""
from __future__ import annotations

import numpy as np
from numba import njit


def _inline(fn):
    """A compiled, always-inlined copy of fn; ``fn.py_func`` stays callable from Python."""
    return njit(cache=True, inline="always")(fn)


@_inline
def state_size(n):
    """Length of the state vector of a chain of n layers: 2 (n + 1) positions and velocities,
    then D and W."""
    return 2 * n + 4


@_inline
def impactor_body(n):
    """Body index of the impactor (layers are bodies 0..n-1); also its position index."""
    return n


@_inline
def top_layer_body(n):
    """Body index of layer N, the one in contact with the impactor; also its position index."""
    return n - 1


@_inline
def velocity_offset(n):
    """Index of the first velocity: body b's velocity is x[velocity_offset(n) + b]."""
    return n + 1


@_inline
def dissipated_index(n):
    """Index of D, the energy dissipated by the dashpots."""
    return 2 * n + 2


@_inline
def work_index(n):
    """Index of W, the work done on the impactor by the external force."""
    return 2 * n + 3


@_inline
def drive_position_index(n):
    """Index of y_d, the driving body's position (drive layout only)."""
    return 2 * n + 4


@_inline
def drive_velocity_index(n):
    """Index of v_d, the driving body's velocity (drive layout only)."""
    return 2 * n + 5


#: Components the drive adds to the state (y_d, v_d).
DRIVE_STATES = 2


@_inline
def overlap(x, n):
    """Contact overlap d = y_N - y_{N+1} of state x (contact where d > 0)."""
    return x[n - 1] - x[n]


class StateLayout:
    """Indices and slices of the state vector of a chain of ``n_layers`` layers (read-only).

    Attributes:
        n_layers: N; n_bodies: N + 1 (the layers, then the impactor); size: 2N + 4, or
            2N + 6 with ``drive`` (the drive's y_d, v_d appended).
        drive: whether the drive states exist; drive_position, drive_velocity: their
            indices (None without the drive).
        positions, velocities: slices over all N + 1 bodies; layer_positions,
            layer_velocities: over the N layers only.
        impactor: the impactor's body index (N); impactor_position, impactor_velocity,
            dissipated (D), work (W): indices into x; energy_states: slice(D, W + 1).
    """

    __slots__ = ("n_layers", "n_bodies", "size", "impactor", "top_layer", "positions",
                 "layer_positions", "velocities", "layer_velocities", "impactor_position",
                 "impactor_velocity", "dissipated", "work", "energy_states", "drive",
                 "drive_position", "drive_velocity")

    def __init__(self, n_layers: int, drive: bool = False):
        n = int(n_layers)
        drive = bool(drive)
        nv = velocity_offset.py_func(n)
        imp = impactor_body.py_func(n)
        values = {
            "n_layers": n, "n_bodies": imp + 1,
            "size": state_size.py_func(n) + (DRIVE_STATES if drive else 0),
            "impactor": imp, "top_layer": top_layer_body.py_func(n),
            "positions": slice(0, imp + 1), "layer_positions": slice(0, imp),
            "velocities": slice(nv, nv + imp + 1), "layer_velocities": slice(nv, nv + imp),
            "impactor_position": imp, "impactor_velocity": nv + imp,
            "dissipated": dissipated_index.py_func(n), "work": work_index.py_func(n),
            "energy_states": slice(dissipated_index.py_func(n), work_index.py_func(n) + 1),
            "drive": drive,
            "drive_position": drive_position_index.py_func(n) if drive else None,
            "drive_velocity": drive_velocity_index.py_func(n) if drive else None,
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"StateLayout is read-only ({name})")

    def __repr__(self) -> str:
        return f"StateLayout(n_layers={self.n_layers}{', drive=True' if self.drive else ''})"

    def __eq__(self, other) -> bool:
        return (isinstance(other, StateLayout) and other.n_layers == self.n_layers
                and other.drive == self.drive)

    def __hash__(self) -> int:
        return hash(("StateLayout", self.n_layers, self.drive))

    def __reduce__(self):
        return StateLayout, (self.n_layers, self.drive)

    def position_index(self, body: int) -> int:
        """Index of body's displacement (0-based body; layer n is body n - 1)."""
        return self._body(body)

    def velocity_index(self, body: int) -> int:
        """Index of body's velocity (0-based body; layer n is body n - 1)."""
        return velocity_offset.py_func(self.n_layers) + self._body(body)

    def _body(self, body) -> int:
        body = int(body)
        if not 0 <= body < self.n_bodies:
            raise ValueError(f"body {body} is out of range: 0..{self.n_bodies - 1} "
                             f"(layers 0..{self.n_layers - 1}, impactor {self.impactor})")
        return body

    def masses(self, layer_mass_kg: float, impactor_mass_kg: float) -> np.ndarray:
        """Mass of every body [kg]: the N layers, then the impactor."""
        m = np.full(self.n_bodies, float(layer_mass_kg))
        m[self.impactor] = float(impactor_mass_kg)
        return m

    def impact_state(self, impact_velocity_m_per_s: float) -> np.ndarray:
        """The state at the instant of impact: all at rest, the impactor moving at -V (with
        the drive: the driving body with it, at y_d = 0, v_d = -V, until set_drive)."""
        x = np.zeros(self.size)
        x[self.impactor_velocity] = -float(impact_velocity_m_per_s)
        if self.drive:
            x[self.drive_velocity] = -float(impact_velocity_m_per_s)
        return x

    def kinetic_energies(self, x: np.ndarray, masses: np.ndarray) -> np.ndarray:
        """KE of every body [J] for state x (or states along the last axis)."""
        return 0.5 * masses * x[..., self.velocities] ** 2

    def overlap(self, x: np.ndarray):
        """Contact overlap d = y_N - y_{N+1} [m] for state x (or states along the last axis)."""
        return x[..., self.top_layer] - x[..., self.impactor_position]

    def strains(self, x: np.ndarray, cell_length_m: float) -> np.ndarray:
        """Strain u_n / a of every spring for state x (or states along the last axis)."""
        return np.diff(x[..., self.layer_positions], axis=-1, prepend=0.0) / cell_length_m
