"""The communication step as C callbacks, for the status shim's fast path (numba cfunc).

A master's every-step calls (fmi2DoStep, fmi2GetReal of scalar outputs, fmi2SetReal of the
port's inputs) reach the chain through three Python layers (pythonfmu's C++, its Python
slave, the FMI checks) at ~25 us a call, many times the physics of a step.  The status shim
(fmu_src/status_shim/fast_path.c) can call these two functions instead, in C, without the
interpreter:

    do_step(t, h, arrays, dims, live) -> DONE, or FALLBACK (the shim then forwards the call
        to the Python slave, which gives the answer: an error message, a Discard)
    output(k, arrays, dims, live) -> scalar output k (comm_step.OUTPUTS)

They run comm_step's functions, the ones the Python slave runs, on the same arrays (their
addresses in ``arrays``, in ARRAYS' order; ``dims`` and ``live`` comm_step's vectors), so a
master may mix fast and forwarded calls freely.  do_step takes the happy path only: the
FMI checks that pass there (a finite step > 0 from the FMU's current time, within the stop
time and the longest run) are the Python slave's own (pythonfmu_fixes._check_step,
BistableAbsorber.do_step), and anything else, including a failed integration (its status in
live[L_FAILED]), is left to the slave.

``Handles(comm)`` holds a CommStep's array addresses, rebuilt when the simulation's arrays
are replaced (reset, set_state).  Compiled once per process on first use, cached on disk.
"""
from __future__ import annotations

import math

import numpy as np
from numba import carray, cfunc, types

from .comm_step import (D_HI, D_LO, D_N, D_N_KEEP, D_N_OUT_TIMES, D_NS, L_FAILED,
                        L_FAST_STEPS, L_FMI_TIME, L_SPAN, L_T_START, L_T_STOP, N_DIMS, N_LIVE,
                        new_communication_point, scalar_output, step_or_keep)
from .dop853_state import INTERPOLATOR_POWER, N_STAGES_EXTENDED, N_WORK, jit
from .equations import N_PARAMS

DONE, FALLBACK = 0, 1
#: the arrays, by position in ``arrays``
ARRAYS = ("x", "xc", "x_old", "f", "K", "F", "atol", "sv", "W", "p", "ke_max", "t_at_max",
          "ke_max_prev", "t_at_max_prev", "masses", "t_out", "y_out", "out_pos", "drive_in",
          "scratch", "keep")
_N_SV = 15

_STEP = types.int64(types.float64, types.float64, types.CPointer(types.voidptr),
                    types.CPointer(types.int64), types.CPointer(types.float64))
_OUTPUT = types.float64(types.int64, types.CPointer(types.voidptr), types.CPointer(types.int64),
                        types.CPointer(types.float64))


@jit
def _views(a, d):
    """The arrays at the addresses a (ARRAYS' order), sized from dims d."""
    ns, nb, n_out = d[D_NS], d[D_N] + 1, d[D_N_OUT_TIMES]
    f8 = np.float64
    ig = (carray(a[0], (ns,), f8), carray(a[1], (ns,), f8), carray(a[2], (ns,), f8),
          carray(a[3], (ns,), f8), carray(a[4], (N_STAGES_EXTENDED, ns), f8),
          carray(a[5], (INTERPOLATOR_POWER, ns), f8), carray(a[6], (ns,), f8),
          carray(a[7], (_N_SV,), f8), carray(a[8], (N_WORK, ns), f8))
    p = carray(a[9], (N_PARAMS,), f8)
    pk = (carray(a[10], (nb,), f8), carray(a[11], (nb,), f8), carray(a[12], (nb,), f8),
          carray(a[13], (nb,), f8), carray(a[14], (nb,), f8), d[D_LO], d[D_HI])
    out = (carray(a[15], (n_out,), f8), carray(a[16], (n_out, ns), f8),
           carray(a[17], (1,), np.int64))
    keep = carray(a[20], (d[D_N_KEEP],), f8)
    return ig, p, pk, out, carray(a[18], (3,), f8), carray(a[19], (2, ns), f8), keep


@cfunc(_STEP, cache=True)
def do_step(t, h, a, d, lv):
    live = carray(lv, (N_LIVE,), np.float64)
    if not (math.isfinite(t) and math.isfinite(h)) or h <= 0.0:
        return FALLBACK
    now = live[L_FMI_TIME]
    if abs(t - now) > 1e-12 * max(1.0, abs(now)):  # pythonfmu_fixes.same_time
        return FALLBACK
    # the step ends at the master's t + h (FMI: one addition, no accumulated round-off), but
    # never before the FMU's time (a matching t slightly behind it with a tiny h)
    t_end = max(t + h, now)
    t_target = t_end - live[L_T_START]
    t_stop = live[L_T_STOP]
    if t_target > t_stop * (1 + 1e-12) + 1e-300 or t_target > live[L_SPAN]:
        return FALLBACK
    t_run = min(t_target, t_stop)
    dims = carray(d, (N_DIMS,), np.int64)
    ig, p, pk, out, drive_in, scratch, keep = _views(a, dims)
    status = step_or_keep(t_run, ig, p, dims[D_N], pk, out, drive_in, live, dims, scratch, keep)
    if status < 0:  # the instance is as before: the slave answers with the Discard
        live[L_FAILED] = status
        return FALLBACK
    live[L_FMI_TIME] = t_end
    new_communication_point(live, t_run)
    live[L_FAST_STEPS] += 1.0
    return DONE


@cfunc(_OUTPUT, cache=True)
def output(k, a, d, lv):
    live = carray(lv, (N_LIVE,), np.float64)
    dims = carray(d, (N_DIMS,), np.int64)
    ig, p, pk, _, _, scratch, _ = _views(a, dims)
    return scalar_output(k, ig, p, dims[D_N], pk, scratch, live, dims)


class Handles:
    """The addresses of a CommStep's arrays for the C callbacks (``arrays``), rebuilt only
    where the simulation's arrays were replaced since (``update``)."""

    def __init__(self, comm):
        self.comm = comm
        self._held = ()
        self.arrays = np.zeros(len(ARRAYS), dtype=np.uint64)

    def update(self) -> bool:
        """Point ``arrays`` at the simulation's arrays as they are now; True if they moved."""
        comm = self.comm
        ig, p, _, pk, out, drive_in = comm.sim.compiled_arguments()
        held = (*ig, p, *pk[:5], *out, drive_in, comm.scratch, comm.keep)
        if len(held) == len(self._held) and all(x is y for x, y in zip(held, self._held)):
            return False
        for i, arr in enumerate(held):
            if not (arr.flags.c_contiguous and arr.dtype in (np.float64, np.int64)):
                raise ValueError(f"fast path: array {ARRAYS[i]} is not a C-contiguous "
                                 "float64/int64 array")
            self.arrays[i] = arr.ctypes.data
        comm.dims[D_N_OUT_TIMES] = out[0].size
        comm.dims[D_N_KEEP] = comm.keep.size
        self._held = held
        return True


#: the C addresses of the two callbacks
DO_STEP_ADDRESS, OUTPUT_ADDRESS = do_step.address, output.address
