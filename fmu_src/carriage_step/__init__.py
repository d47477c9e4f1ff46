"""The drop-tower carriage's kinematic-port step, compiled (numba), for its FMU (DropCarriage).

Over a communication step of length h the carriage feels the reaction to the force on the
absorber's striker, extrapolated from the step's start, F + dF tau (0 <= tau <= h), and
gravity:

    Mc y'' = -(F + dF tau) - Mc g

a polynomial in tau, advanced exactly (``kinematic_step``).  The FMU's Python slave and the
status shim's fast path (fmu_src/status_shim/fast_path.c) both run this function, the shim
through the two C callbacks ``do_step`` and ``output`` on the vector ``live`` the slave owns
(the L_* slots), so that a master may mix the two paths call by call and get the same bits.
Bundled into the carriage's FMU and loaded from a per-user copy keyed by its content
(fmu_base.load_package), so that numba's cache outlives the FMU's extraction.
"""
import math

import numpy as np
from numba import carray, cfunc, njit, types

(L_FMI_TIME,    # the FMU's communication time [s]
 L_Y, L_V, L_A,  # the carriage's position, velocity [m, m/s], its acceleration at that point
 L_F, L_DF,     # the inputs F_drive [N], dF_drive [N/s] as last set
 L_MC, L_G,     # Mc [kg], g [m/s2]
 L_MAX_STEP,    # the longest step accepted [s] (0: any)
 L_FAST_STEPS,  # fast-path steps since the slave last looked
 L_INPUTS_SET,  # the fast path set inputs since the slave last looked
 ) = range(11)
N_LIVE = 16
#: the outputs the fast path answers, by index (live slot)
OUTPUTS = {"y_carriage": L_Y, "v_carriage": L_V, "a_carriage": L_A}
INPUTS = {"F_drive": L_F, "dF_drive": L_DF}
DONE, FALLBACK = 0, 1


@njit(cache=True)
def kinematic_step(y, v, h, f, df, mc, g):
    """(y, v, a) after a step h from (y, v): Mc y'' = -(f + df tau) - Mc g, exactly; a is the
    acceleration at the step's end (the force extrapolated there)."""
    y_new = y + v * h - 0.5 * g * h * h - (0.5 * f * h * h + df * h ** 3.0 / 6.0) / mc
    v_new = v - g * h - (f * h + 0.5 * df * h * h) / mc
    return y_new, v_new, -g - (f + df * h) / mc


_STEP = types.int64(types.float64, types.float64, types.CPointer(types.voidptr),
                    types.CPointer(types.int64), types.CPointer(types.float64))
_OUTPUT = types.float64(types.int64, types.CPointer(types.voidptr), types.CPointer(types.int64),
                        types.CPointer(types.float64))


@cfunc(_STEP, cache=True)
def do_step(t, h, arrays, dims, lv):
    """The slave's do_step on its happy path (pythonfmu_fixes._check_step, the max_step_size
    rule), else FALLBACK: the slave answers."""
    live = carray(lv, (N_LIVE,), np.float64)
    if not (math.isfinite(t) and math.isfinite(h)) or h <= 0.0:
        return FALLBACK
    now = live[L_FMI_TIME]
    if abs(t - now) > 1e-12 * max(1.0, abs(now)):  # pythonfmu_fixes.same_time
        return FALLBACK
    if live[L_MAX_STEP] > 0 and h > live[L_MAX_STEP] * (1 + 1e-12):
        return FALLBACK  # the slave's fmi2Discard, with its message
    y, v, a = kinematic_step(live[L_Y], live[L_V], h, live[L_F], live[L_DF], live[L_MC],
                             live[L_G])
    live[L_Y], live[L_V], live[L_A] = y, v, a
    live[L_FMI_TIME] = t + h
    live[L_FAST_STEPS] += 1.0
    return DONE


@cfunc(_OUTPUT, cache=True)
def output(k, arrays, dims, lv):
    """Output k: the live slot of OUTPUTS."""
    return carray(lv, (N_LIVE,), np.float64)[k]


DO_STEP_ADDRESS, OUTPUT_ADDRESS = do_step.address, output.address
