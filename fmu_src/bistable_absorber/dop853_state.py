"""The DOP853 integrator's persistent state: the scalar vector's layout, the array groups,
the status codes and how the pieces are compiled (one place for all the dop853_* modules).

Every array is sized from the state x itself (ns = x.size), never from N, so that a state
with more components than the chain's 2N + 4 integrates the same way.
"""
from collections import namedtuple

from numba import njit

from . import dop853_coefficients as _c

N_STAGES = _c.N_STAGES
N_STAGES_EXTENDED = _c.N_STAGES_EXTENDED
INTERPOLATOR_POWER = _c.INTERPOLATOR_POWER

# Layout of the scalar vector sv.
SV_T, SV_H_NEXT, SV_T_OLD, SV_T_STOP, SV_RTOL, SV_NFEV, SV_NACC, SV_NREJ, SV_E0, \
    SV_EERR_MAX, SV_DENSE_OK, SV_H_LAST, SV_MAX_STEPS, SV_EERR_LAST, SV_NCROSS = range(15)
N_SV = 15

# Status codes returned by advance().
REACHED_TARGET = 0
REACHED_STOP = 1
STEP_TOO_SMALL = -1
TOO_MANY_STEPS = -2
NOT_FINITE = -3

#: The integrator's arrays (length ns = x.size unless said): the state x at t, the low-order
#: part xc of x that double rounding lost, x_old at the start of the last step, f = dx/dt at
#: t, the stages K (N_STAGES_EXTENDED x ns), the dense-output coefficients F
#: (INTERPOLATOR_POWER x ns) of the last step, the absolute tolerances atol, the scalars sv
#: (SV_* indices) and the scratch rows W (N_WORK x ns: no allocation inside advance()).
Integrator = namedtuple("Integrator", "x xc x_old f K F atol sv W")
#: KE maxima of the bodies lo <= b < hi (0-based; layer n is b = n - 1, the impactor b = N):
#: running maximum and its time, both as they were before the last step, and the bodies'
#: masses (layout.StateLayout.masses).
Peaks = namedtuple("Peaks", "ke_max t_at_max ke_max_prev t_at_max_prev masses lo hi")
#: States at the ascending times t_out are written to y_out[k] as steps pass them; pos[0] is
#: the next k.
Outputs = namedtuple("Outputs", "t_out y_out pos")
#: The scratch rows of W by name: the trial step's solution x_new, its compensation xc_new
#: and derivative f_new, a stage argument xs, and the error norm's squares q5, q3.
Workspace = namedtuple("Workspace", "x_new xc_new f_new xs q5 q3")
N_WORK = len(Workspace._fields)

# How the pieces are compiled, so that splitting the step loop costs nothing measurable. A
# numba function holds a reference to each array it is passed (an atomic increment and
# decrement per array and call, ~10 ns), unless numba's reference-count pruning proves them
# unneeded, which it does in a function that calls no other compiled function and inlines
# none with array arguments inside a loop. So the step-size control loop lives in advance()
# (its arguments are held once per call), and the pieces it calls once per step are leaves or
# call only leaves (the stage kernels, equations.rhs_into: the stages go into the rows of K,
# no array view per stage); only small scalar helpers are inlined (inline).
# error_model="numpy": a float division by zero gives inf instead of raising, so that no
# zero test sits in a loop (it kept the error norm's loop from vectorising).
jit = njit(cache=True, error_model="numpy")
inline = njit(cache=True, inline="always", error_model="numpy")


@jit
def workspace(W):
    """The named scratch rows of W (Workspace; views, no allocation)."""
    return Workspace(W[0], W[1], W[2], W[3], W[4], W[5])
