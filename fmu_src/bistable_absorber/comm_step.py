"""One communication step of the FMU and its scalar outputs, compiled (numba).

An FMU's fmi2DoStep is, for the chain, always the same few things: take the coupling port's
inputs (F_ext; the drive's y_d, v_d, a_d) where they changed, advance to the step's end within
a budget of integrator steps (ending steps there where an input may change), and with a port
track the contact force's continuous-time maximum after every internal step; an
fmi2GetReal then reads outputs at the communication point from the last step's dense output.
This module is the one owner of those rules, for both ways in: the FMU's Python slave
(``CommStep.advance``, ``CommStep.output``) and the status shim's C fast path, which calls
the same functions compiled as C callbacks (fast_path.py) on the same arrays, so that the
two give the same numbers to the bit and a master may mix them call by call.

Everything a step reads or writes besides the ChainSimulation's arrays lives in one float64
vector ``live`` (the L_* slots: the FMU's time, the inputs as last set, the contact peak, the
scalar outputs computed at this communication point and which groups of them are known) and
one int64 vector ``dims`` (the D_* slots: sizes and the build's options), both owned by
``CommStep``.
"""
from __future__ import annotations

import math

import numpy as np

from . import dop853 as _dp
from .dop853_dense import build_dense, interval_peak
from .dop853_state import (N_STAGES, REACHED_TARGET, SV_DENSE_OK, SV_EERR_MAX, SV_H_LAST,
                           SV_NACC, SV_NFEV, SV_NREJ, SV_T, SV_T_OLD, Integrator, inline,
                           jit, workspace)
from .equations import (P_ADRIVE, P_FEXT, P_KC, contact_force, drive_force, drive_force_rate,
                        energy_terms, rhs)
from .layout import drive_position_index, drive_velocity_index, velocity_offset

# -- the live vector: what a communication step shares between the slave and the shim ---------
(L_FMI_TIME,     # the FMU's communication time [s] (FMI time, from startTime)
 L_T_START,      # startTime [s]: run time t = FMI time - startTime
 L_T_STOP,       # the run's stop time [s] (run time; inf: none)
 L_SPAN,         # the longest run allowed [s] (validation.SPAN_MAX_T_S T_s)
 L_T_NOW,        # run time of the communication point the outputs are for [s]
 L_FAST_STEPS,   # fast-path steps since the slave last looked (CommStep.take_fast_steps)
 L_FAILED,       # the status of a fast-path step that failed (0: none), for the slave's Discard
 L_BUDGET,       # the step budget (accepted + rejected steps) of the last advance
 L_F_EXT, L_Y_DRIVE, L_V_DRIVE, L_A_DRIVE,  # the port's inputs as last set
 L_INPUTS_SET,   # the fast path set inputs since the slave last looked
 L_PEAK, L_T_PEAK,  # the contact force's running maximum [N] and its run time [s]
 ) = range(15)
#: the inputs, in their slots' order (the slave's attribute names)
INPUT_SLOTS = {"F_ext": L_F_EXT, "y_drive": L_Y_DRIVE, "v_drive": L_V_DRIVE, "a_drive": L_A_DRIVE}

# The scalar outputs, by index k (live[L_OUT + k]), and the groups computed together
# (live[L_KNOWN + g] = 1 once group g is known at this communication point).
OUTPUTS = ("KE_mid", "KE_mid_max", "t_KE_mid_max", "KE_impactor", "y_impactor", "v_impactor",
           "contact_force", "contact_overlap", "E_kinetic", "E_spring", "E_contact",
           "E_dissipated", "W_external", "energy_error", "F_drive", "dF_drive",
           "contact_force_max", "t_contact_force_max")
(O_KE_MID, O_KE_MID_MAX, O_T_KE_MID_MAX, O_KE_IMPACTOR, O_Y_IMPACTOR, O_V_IMPACTOR,
 O_CONTACT_FORCE, O_CONTACT_OVERLAP, O_E_KINETIC, O_E_SPRING, O_E_CONTACT, O_E_DISSIPATED,
 O_W_EXTERNAL, O_ENERGY_ERROR, O_F_DRIVE, O_DF_DRIVE, O_CONTACT_FORCE_MAX,
 O_T_CONTACT_FORCE_MAX) = range(len(OUTPUTS))
G_STATE, G_MID, G_CONTACT, G_ENERGIES, G_EERR, G_DRIVE, G_PEAK = range(7)
GROUP_OF_OUTPUT = (G_STATE, G_MID, G_MID, G_STATE, G_STATE, G_STATE, G_CONTACT, G_CONTACT,
                   G_ENERGIES, G_ENERGIES, G_ENERGIES, G_ENERGIES, G_ENERGIES, G_EERR,
                   G_DRIVE, G_DRIVE, G_PEAK, G_PEAK)
N_GROUPS = 7
L_KNOWN = 16
L_OUT = L_KNOWN + N_GROUPS
# where the last failed step got to, for its message (the instance itself is put back)
(L_FAIL_T,       # the run time it reached [s]
 L_FAIL_STEPS,   # the run's steps (accepted + rejected) counted when it failed
 ) = range(L_OUT + len(OUTPUTS), L_OUT + len(OUTPUTS) + 2)
#: the live vector's length (room to spare: the C callbacks of fast_path.py take it as is)
N_LIVE = 64
assert L_FAIL_STEPS < N_LIVE
_G = np.array(GROUP_OF_OUTPUT, dtype=np.int64)

# -- dims: sizes and options -----------------------------------------------------------------
(D_NS, D_N, D_LO, D_HI, D_N_OUT_TIMES, D_PORT, D_DRIVE, D_MAX_STEPS,
 D_STEPS_PER_CALL, D_CHECK_OUTPUTS, D_N_KEEP) = range(11)
N_DIMS = 16  # room to spare, as for live

#: the status of a step whose outputs at its end are not finite (dop853's failures are -1..-3)
OUTPUTS_NOT_FINITE = -10
#: above this rtol every step checks that its outputs are finite (outputs_finite) and fails
#: with OUTPUTS_NOT_FINITE where they are not.  Measured (N = 10, both materials, undamped and
#: damped, with and without the kinematic port, one step of T_s/100 and 100 of them): at rtol
#: <= 1e-3 KE_mid_max is within 1 % of rtol 1e-12's and every output finite; at 0.05 off by
#: up to 70 %, at 0.1 by up to 140x, from 0.2 steps fail, from 0.3 an accepted step's dense
#: output overflows (contact_force, E_kinetic, E_spring, E_contact inf or NaN).  The check
#: costs about one communication step (~2.8 us at N = 100), so runs at the tolerances in use
#: (1e-12 .. 1e-3) do not pay it.
RTOL_CHECK_OUTPUTS = 1e-3


@jit
def contact_peak_step(ig, p, n, peak):
    """After an accepted step: the largest contact force on the step's dense output into the
    running maximum (peak[0] [N], at run time peak[1] [s]) if it beats it.

    Steps never cross a contact change (the integrator ends them at the crossing), so a step
    either has d = y_N - y_{N+1} >= 0 throughout or no contact; the force grows with d, so
    its maximum is at the largest d, found on the 7th-order interpolant (linear in each
    component's coefficients: the overlap's are layer N's minus the impactor's)."""
    x, x_old, sv, F = ig.x, ig.x_old, ig.sv, ig.F
    top, imp = n - 1, n
    if x[top] - x[imp] <= 0.0 and x_old[top] - x_old[imp] <= 0.0:
        return  # no contact in this step
    build_dense(ig, p, n, workspace(ig.W).xs)
    coeff = np.empty((F.shape[0], 1))
    for r in range(F.shape[0]):
        coeff[r, 0] = F[r, top] - F[r, imp]
    start = np.empty(1)
    start[0] = x_old[top] - x_old[imp]
    d_max, theta = interval_peak(coeff, start, 0, 1.0)
    force = contact_force(d_max, p)
    if force > peak[0]:
        peak[0] = force
        peak[1] = sv[SV_T_OLD] + theta * sv[SV_H_LAST]


@jit
def _take_inputs(ig, p, n, drive_in, live, dims):
    """The port's inputs as the step starts: F_ext, then the drive where it changed (unchanged,
    the absorber keeps extrapolating it: sub-steps of one master step); each change also
    changes the derivative at t (ChainSimulation.set_external_force, set_drive)."""
    x, xc, f, sv = ig.x, ig.xc, ig.f, ig.sv
    if live[L_F_EXT] != p[P_FEXT]:
        p[P_FEXT] = live[L_F_EXT]
        rhs(x, p, n, f)
        sv[SV_NFEV] += 1
    if dims[D_DRIVE] != 0:
        y, v, a = live[L_Y_DRIVE], live[L_V_DRIVE], live[L_A_DRIVE]
        if y != drive_in[0] or v != drive_in[1] or a != drive_in[2]:
            i, j = drive_position_index(n), drive_velocity_index(n)
            x[i], x[j] = y, v
            xc[i] = xc[j] = 0.0  # exact values now
            p[P_ADRIVE] = a
            drive_in[0], drive_in[1], drive_in[2] = y, v, a
            rhs(x, p, n, f)
            sv[SV_NFEV] += 1


@jit
def advance_comm(t_target, ig_fields, p, n, pk_fields, out_fields, drive_in, live, dims):
    """One fmi2DoStep of the chain: to run time t_target (<= the run's stop time).

    With a port: the inputs first (_take_inputs), steps end at t_target (an input may change
    there), one step at a time with contact_peak_step after each. The call's budget is
    dims[D_STEPS_PER_CALL] more steps (accepted + rejected), within the run's
    dims[D_MAX_STEPS]; live[L_BUDGET] says it. Returns dop853's status (REACHED_TARGET,
    REACHED_STOP at the run's stop time, or a negative failure code)."""
    ig = Integrator(*ig_fields)
    sv = ig.sv
    port = dims[D_PORT] != 0
    if port:
        _take_inputs(ig, p, n, drive_in, live, dims)
    max_steps = float(dims[D_MAX_STEPS])
    t_stop, budget = _dp.limit_call(sv, t_target, port, max_steps,
                                    float(dims[D_STEPS_PER_CALL]))
    live[L_BUDGET] = budget
    if port:
        peak = live[L_PEAK:L_T_PEAK + 1]
        status = REACHED_TARGET
        while status == REACHED_TARGET and sv[SV_T] < t_target:
            status = _dp.advance(np.nextafter(sv[SV_T], np.inf), ig_fields, p, n, pk_fields,
                                 out_fields)  # exactly one step
            if status < 0:
                break
            contact_peak_step(ig, p, n, peak)
    else:
        status = _dp.advance(t_target, ig_fields, p, n, pk_fields, out_fields)
    return _dp.end_call(sv, t_stop, max_steps, status)


# -- a failed step leaves the instance as before the call -------------------------------------
# FMI 3.0 section 2.2.3: fmi3Discard means "the call was not successful and the FMU is in the
# same state as before the call" (and "the computation may continue").  So a step that may
# move the integrator first copies what it can change and what is still to be read into one
# float64 vector ``keep`` (CommStep.keep), and a failure copies it back: the integrator's
# scalars, x, xc and f, the tracked KE maxima, the parameters (the port's inputs go into
# them), the drive as last applied, the contact peak and the output position; and where the
# communication point lies inside the last step (its outputs are read off that step's dense
# output: the impactor build, between integrator steps), x_old, the maxima before that step
# and its dense output -- F once built, else the stages K[:N_STAGES + 1] it is built from.
# What is left out is dead: nothing reads it before the next step overwrites it (the
# tolerances never change, W is scratch; where the communication point is the last step's
# end, as with a port, no output reads the step's interior).  The copy is 7-31 KB at N = 100.

@inline
def _keep_array(a, keep, o, save):
    """a (any shape, C-contiguous) into keep[o:] (save) or back; the offset after it."""
    flat = a.reshape(a.size)
    m = flat.size
    if save:
        keep[o:o + m] = flat
    else:
        flat[:] = keep[o:o + m]
    return o + m


@jit
def _keep_all(ig_fields, p, pk_fields, out_fields, drive_in, live, keep, save):
    """What a step can change and is still to be read into keep (save) or back from it."""
    ig = Integrator(*ig_fields)
    if save:  # whether the last step's interior is still to be read
        keep[0] = 1.0 if live[L_T_NOW] < ig.sv[SV_T] else 0.0
    o = _keep_array(ig.sv, keep, 1, save)  # (restored first: its dense flag, below)
    o = _keep_array(ig.x, keep, o, save)
    o = _keep_array(ig.xc, keep, o, save)
    o = _keep_array(ig.f, keep, o, save)
    o = _keep_array(pk_fields[0], keep, o, save)  # ke_max
    o = _keep_array(pk_fields[1], keep, o, save)  # t_at_max
    o = _keep_array(p, keep, o, save)
    o = _keep_array(drive_in, keep, o, save)
    pos = out_fields[2]
    if save:
        keep[o], keep[o + 1], keep[o + 2] = live[L_PEAK], live[L_T_PEAK], float(pos[0])
    else:
        live[L_PEAK], live[L_T_PEAK], pos[0] = keep[o], keep[o + 1], int(keep[o + 2])
    if keep[0] != 0.0:
        o = _keep_array(ig.x_old, keep, o + 3, save)
        o = _keep_array(pk_fields[2], keep, o, save)  # ke_max_prev
        o = _keep_array(pk_fields[3], keep, o, save)  # t_at_max_prev
        if ig.sv[SV_DENSE_OK] != 0.0:
            _keep_array(ig.F, keep, o, save)
        else:
            _keep_array(ig.K[:N_STAGES + 1], keep, o, save)


@jit
def step_or_keep(t_run, ig_fields, p, n, pk_fields, out_fields, drive_in, live, dims, scratch,
                 keep):
    """advance_comm to run time t_run, with the outputs there checked where dims asks
    (D_CHECK_OUTPUTS: OUTPUTS_NOT_FINITE where they are not finite); a failed step puts back
    what it changed that is still to be read (``keep``: the instance is as before the call)
    and leaves where it got to in live[L_FAIL_*].  Returns the status (negative: failed)."""
    sv = ig_fields[7]
    moves = dims[D_PORT] != 0 or t_run > sv[SV_T]  # else only dense output: nothing changes
    if moves:
        _keep_all(ig_fields, p, pk_fields, out_fields, drive_in, live, keep, True)
    status = advance_comm(t_run, ig_fields, p, n, pk_fields, out_fields, drive_in, live, dims)
    if status >= 0 and dims[D_CHECK_OUTPUTS] != 0 and not outputs_finite(
            t_run, ig_fields, p, n, pk_fields, scratch, dims):
        status = OUTPUTS_NOT_FINITE
    if status < 0:
        live[L_FAIL_T], live[L_FAIL_STEPS] = sv[SV_T], sv[SV_NACC] + sv[SV_NREJ]
        if moves:
            _keep_all(ig_fields, p, pk_fields, out_fields, drive_in, live, keep, False)
    return status


@jit
def _mid_max(ig, p, n, pk_fields, t):
    """(max KE of layer N/2 over [0, t], its run time): the tracked maximum, or where t lies
    inside the last step, the maximum before it and the step's part up to t on the dense
    output (ChainSimulation.ke_max_until)."""
    sv = ig.sv
    ke_max, t_at_max, ke_max_prev, t_at_max_prev, masses = (pk_fields[0], pk_fields[1],
                                                             pk_fields[2], pk_fields[3],
                                                             pk_fields[4])
    b = n // 2 - 1
    if t >= sv[SV_T] or sv[SV_NACC] == 0:
        return ke_max[b], t_at_max[b]
    best, t_best = ke_max_prev[b], t_at_max_prev[b]
    if t < sv[SV_T_OLD] - 1e-15 * max(1.0, abs(t)):
        return math.nan, math.nan  # not in the last step: nothing can say
    build_dense(ig, p, n, workspace(ig.W).xs)
    h = sv[SV_H_LAST]
    vpk, th = interval_peak(ig.F, ig.x_old, velocity_offset(n) + b, (t - sv[SV_T_OLD]) / h)
    ke = 0.5 * masses[b] * vpk * vpk
    if ke > best:
        best, t_best = ke, sv[SV_T_OLD] + th * h
    return best, t_best


@jit
def _state_at(ig, p, n, t, xq):
    """The state at run time t (in the last step) into xq (ChainSimulation.state_at)."""
    _dp.interpolate(t, ig, p, n, xq)


@jit
def outputs_finite(t, ig_fields, p, n, pk_fields, scratch, dims):
    """Whether the outputs at run time t (in the last step) are finite: the state there (every
    per-layer output is computed from it), the scalar outputs' expressions on it (_compute_group)
    and the tracked KE maxima.  Writes only scratch, so a failing step's outputs stay those of
    the last communication point."""
    ig = Integrator(*ig_fields)
    xq, dq = scratch[0], scratch[1]
    _state_at(ig, p, n, t, xq)
    for j in range(xq.size):
        if not math.isfinite(xq[j]):
            return False
    nv = velocity_offset(n)
    masses = pk_fields[4]
    for b in range(n + 1):
        v = xq[nv + b]
        if not math.isfinite(0.5 * masses[b] * (v * v)):
            return False
    d = xq[n - 1] - xq[n]
    if d > 0 and not math.isfinite(p[P_KC] * d ** 1.5):
        return False
    ek, es, ec, ed, ew = energy_terms(xq, p, n)
    if not (math.isfinite(ek) and math.isfinite(es) and math.isfinite(ec) and math.isfinite(ed)
            and math.isfinite(ew)):
        return False
    ke_max = pk_fields[0]
    for b in range(ke_max.size):
        if not math.isfinite(ke_max[b]):
            return False
    ke, t_ke = _mid_max(ig, p, n, pk_fields, t)
    if not (math.isfinite(ke) and math.isfinite(t_ke)):
        return False
    if dims[D_DRIVE] != 0:
        if t >= ig.sv[SV_T]:
            rate = drive_force_rate(ig.x, ig.f, p, n)
        else:
            rhs(xq, p, n, dq)
            rate = drive_force_rate(xq, dq, p, n)
        if not (math.isfinite(drive_force(xq, p, n)) and math.isfinite(rate)):
            return False
    return True


@jit
def _compute_group(g, ig_fields, p, n, pk_fields, scratch, live, dims):
    """The outputs of group g at the communication point live[L_T_NOW] into live[L_OUT...]
    (the expressions the per-layer outputs use: layout.kinetic_energies, the Hertz law as
    K_c d^1.5, equations.energy_terms, so that KE_mid is KE[N/2] to the bit)."""
    ig = Integrator(*ig_fields)
    t = live[L_T_NOW]
    out = live[L_OUT:]
    xq, dq = scratch[0], scratch[1]
    nv = velocity_offset(n)
    if g == G_MID:
        ke, t_ke = _mid_max(ig, p, n, pk_fields, t)
        out[O_KE_MID_MAX], out[O_T_KE_MID_MAX] = ke, t_ke + live[L_T_START]
    elif g == G_EERR:
        out[O_ENERGY_ERROR] = ig.sv[SV_EERR_MAX]  # the largest departure over the steps
    elif g == G_PEAK:
        out[O_CONTACT_FORCE_MAX] = live[L_PEAK]
        out[O_T_CONTACT_FORCE_MAX] = live[L_T_PEAK] + live[L_T_START]
    elif g == G_DRIVE:
        if t >= ig.sv[SV_T]:  # the step's end: the state and its derivative are there
            out[O_F_DRIVE] = drive_force(ig.x, p, n)
            out[O_DF_DRIVE] = drive_force_rate(ig.x, ig.f, p, n)
        else:
            _state_at(ig, p, n, t, xq)
            rhs(xq, p, n, dq)
            out[O_F_DRIVE] = drive_force(xq, p, n)
            out[O_DF_DRIVE] = drive_force_rate(xq, dq, p, n)
    else:
        _state_at(ig, p, n, t, xq)
        masses = pk_fields[4]
        if g == G_STATE:
            b = n // 2 - 1
            v_mid, v_imp = xq[nv + b], xq[nv + n]
            # as layout.kinetic_energies: (0.5 m) (v^2)
            out[O_KE_MID] = 0.5 * masses[b] * (v_mid * v_mid)
            out[O_KE_IMPACTOR] = 0.5 * masses[n] * (v_imp * v_imp)
            out[O_Y_IMPACTOR], out[O_V_IMPACTOR] = xq[n], xq[nv + n]
        elif g == G_CONTACT:
            d = xq[n - 1] - xq[n]
            out[O_CONTACT_OVERLAP] = d
            out[O_CONTACT_FORCE] = p[P_KC] * d ** 1.5 if d > 0 else 0.0  # pow, as before
        else:
            ek, es, ec, ed, ew = energy_terms(xq, p, n)
            out[O_E_KINETIC], out[O_E_SPRING], out[O_E_CONTACT] = ek, es, ec
            out[O_E_DISSIPATED], out[O_W_EXTERNAL] = ed, ew
    live[L_KNOWN + g] = 1.0


@jit
def scalar_output(k, ig_fields, p, n, pk_fields, scratch, live, dims):
    """Scalar output k (OUTPUTS[k]) at the communication point, its group computed on the
    first read (a master reading two outputs pays for those two)."""
    g = _G[k]
    if live[L_KNOWN + g] == 0.0 or g == G_PEAK:
        _compute_group(g, ig_fields, p, n, pk_fields, scratch, live, dims)
    return live[L_OUT + k]


@jit
def new_communication_point(live, t_now):
    """The outputs are for run time t_now now: none known yet."""
    live[L_T_NOW] = t_now
    for g in range(N_GROUPS):
        live[L_KNOWN + g] = 0.0


class CommStep:
    """The communication steps of one ChainSimulation as an FMU takes them (module docstring).

    Args:
        sim: the run (its arrays are read and advanced in place).
        port, drive: whether the build has a coupling port (F_ext) and the kinematic one.
        steps_per_call: the integrator steps one call may take.
        t_start: FMI startTime [s]; span_s: the longest run allowed [s].
    """

    def __init__(self, sim, port: bool, drive: bool, steps_per_call: int, t_start: float,
                 span_s: float):
        self.sim = sim
        ns, n = sim.layout.size, sim.n
        lo = sim.tracked_bodies
        self.live = np.zeros(N_LIVE)
        self.live[[L_FMI_TIME, L_T_START, L_T_STOP, L_SPAN]] = (t_start, t_start, sim.t_stop,
                                                                 span_s)
        self.dims = np.zeros(N_DIMS, dtype=np.int64)
        d = self.dims
        d[D_NS], d[D_N], d[D_LO], d[D_HI] = ns, n, lo.start, lo.stop
        d[D_PORT], d[D_DRIVE] = bool(port or drive), bool(drive)
        d[D_MAX_STEPS], d[D_STEPS_PER_CALL] = sim.max_steps, steps_per_call
        d[D_CHECK_OUTPUTS] = sim.rtol > RTOL_CHECK_OUTPUTS
        self.scratch = np.zeros((2, ns))  # an interpolated state and its derivative
        ig, p, _, pk, _, drive_in = sim.compiled_arguments()
        kept = (*ig[:5], ig[7], *pk[:4], p, drive_in)  # _keep_all's, at the most (all of K)
        self.keep = np.zeros(sum(a.size for a in kept) + 4)  # step_or_keep's copy
        self.at(0.0)

    # -- the step ------------------------------------------------------------------------
    def set_inputs(self, values: dict) -> None:
        """The port's inputs for the next step ({name: value} of INPUT_SLOTS' names)."""
        for name, value in values.items():
            self.live[INPUT_SLOTS[name]] = value

    def advance(self, t_target: float) -> int:
        """step_or_keep to run time t_target; the status (negative: failed, and the instance
        as before; OUTPUTS_NOT_FINITE where the outputs there are not finite, checked above
        RTOL_CHECK_OUTPUTS)."""
        ig, p, n, pk, out, drive_in = self.sim.compiled_arguments()
        return int(step_or_keep(float(t_target), ig, p, n, pk, out, drive_in, self.live,
                                self.dims, self.scratch, self.keep))

    def failure(self) -> tuple[float, float]:
        """Where the last failed step got to: (run time, the run's steps counted then), for
        its message."""
        return float(self.live[L_FAIL_T]), float(self.live[L_FAIL_STEPS])

    def at(self, t_now: float, fmi_time: float | None = None) -> None:
        """Outputs at run time t_now from now on (none known yet); the FMU's time with it."""
        new_communication_point(self.live, float(t_now))
        if fmi_time is not None:
            self.live[L_FMI_TIME] = fmi_time

    @property
    def t_now(self) -> float:
        return float(self.live[L_T_NOW])

    def take_fast_steps(self) -> tuple[int, bool, int]:
        """(steps the shim's fast path took, whether it set inputs, the status of the step
        that failed there or 0) since the last call; the counts start again."""
        live = self.live
        taken = (int(live[L_FAST_STEPS]), bool(live[L_INPUTS_SET]), int(live[L_FAILED]))
        live[L_FAST_STEPS] = live[L_INPUTS_SET] = live[L_FAILED] = 0.0
        return taken

    @property
    def budget(self) -> float:
        """The step budget of the last advance (accepted + rejected steps of the run)."""
        return float(self.live[L_BUDGET])

    @property
    def fmi_time(self) -> float:
        return float(self.live[L_FMI_TIME])

    def input_value(self, name: str) -> float:
        return float(self.live[INPUT_SLOTS[name]])

    # -- the contact peak ---------------------------------------------------------------------
    @property
    def peak(self) -> tuple[float, float]:
        """(the contact force's running maximum [N], its run time [s])."""
        return float(self.live[L_PEAK]), float(self.live[L_T_PEAK])

    @peak.setter
    def peak(self, value) -> None:
        self.live[L_PEAK], self.live[L_T_PEAK] = value

    # -- outputs ------------------------------------------------------------------------------
    def output(self, name: str) -> float:
        """Scalar output ``name`` (one of OUTPUTS) at the communication point."""
        ig, p, n, pk, _, _ = self.sim.compiled_arguments()
        return float(scalar_output(OUTPUTS.index(name), ig, p, n, pk, self.scratch, self.live,
                                   self.dims))

    def known(self) -> dict:
        """{output: value} of the groups known at this communication point (not the peak's,
        which is always known: ``peak``)."""
        live = self.live
        return {name: float(live[L_OUT + k]) for k, name in enumerate(OUTPUTS)
                if GROUP_OF_OUTPUT[k] != G_PEAK and live[L_KNOWN + GROUP_OF_OUTPUT[k]]}

    def know(self, values: dict) -> None:
        """Outputs known at this communication point (``known``'s dict; whole groups)."""
        for k, name in enumerate(OUTPUTS):
            if name in values:
                self.live[L_OUT + k] = values[name]
                self.live[L_KNOWN + GROUP_OF_OUTPUT[k]] = 1.0
