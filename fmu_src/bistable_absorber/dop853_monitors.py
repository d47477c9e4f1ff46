"""What the integrator watches after each accepted step: the energy balance, the
continuous-time kinetic-energy maxima of the tracked bodies and the requested outputs.

* energy: E = kinetic + spring + contact + dissipated - work of the new state against E_0;
* KE maxima: a cubic Hermite interpolant of each tracked velocity, from data the step already
  has (v and h v' at both ends: x_old, x, K[0] and f), says whether the step holds an interior
  extremum that could beat the running maximum; only then is the 7th-order interpolant built
  and the peak refined on it (dop853_dense.interval_peak);
* outputs: the interpolated state at every requested time the step passed.
"""
import math

from .dop853_dense import build_dense, dense_value, interval_peak
from .dop853_state import SV_E0, SV_EERR_LAST, SV_EERR_MAX, inline, jit
from .equations import conserved_energy, energy_balance_error
from .layout import velocity_offset

# A step's interior peak is refined when its Hermite estimate comes within this fraction
# of the running maximum (the Hermite estimate is accurate to far better than this).
CANDIDATE_MARGIN = 1e-2


@jit
def update_energy(ig, p, n):
    """Energy-balance error |E(x) - E_0| / E_0 of the new state (E_0 = 0: in J) into
    sv[SV_EERR_LAST], its running maximum into sv[SV_EERR_MAX]. False if it is not finite
    (overflowed energies: no "0 error")."""
    sv = ig.sv
    e_err = energy_balance_error(conserved_energy(ig.x, p, n), sv[SV_E0])
    finite = math.isfinite(e_err)
    if finite:
        sv[SV_EERR_LAST] = e_err
        if e_err > sv[SV_EERR_MAX]:
            sv[SV_EERR_MAX] = e_err
    return finite


@inline
def hermite_interior_peak(v0, v1, a0h, a1h):
    """Largest |H(theta)| at interior extrema of the cubic Hermite velocity interpolant.

    a0h, a1h are h times the accelerations at the ends. Returns -1 if there is no interior
    extremum (then |v| is largest at an end of the step)."""
    qa = 6.0 * v0 + 3.0 * a0h - 6.0 * v1 + 3.0 * a1h
    qb = -6.0 * v0 - 4.0 * a0h + 6.0 * v1 - 2.0 * a1h
    qc = a0h
    r1 = -1.0
    r2 = -1.0
    if abs(qa) < 1e-300:
        if qb != 0.0:
            r1 = -qc / qb
    else:
        disc = qb * qb - 4.0 * qa * qc
        if disc >= 0.0:
            sq = math.sqrt(disc)
            r1 = (-qb - sq) / (2.0 * qa)
            r2 = (-qb + sq) / (2.0 * qa)
    best = -1.0
    for th in (r1, r2):
        if 0.0 < th < 1.0:
            h00 = (1.0 + 2.0 * th) * (1.0 - th) ** 2
            h10 = th * (1.0 - th) ** 2
            h01 = th * th * (3.0 - 2.0 * th)
            h11 = th * th * (th - 1.0)
            val = abs(h00 * v0 + h10 * a0h + h01 * v1 + h11 * a1h)
            if val > best:
                best = val
    return best


@inline
def peak_candidate(v0, v1, a0h, a1h, mass, ke_max):
    """Whether the Hermite interpolant of a velocity over a step (v0, v1 and h times the
    accelerations at its ends) has an interior extremum whose KE comes within
    CANDIDATE_MARGIN of the running maximum ke_max: then the 7th-order interpolant is worth
    building (refine_peaks)."""
    peak = hermite_interior_peak(v0, v1, a0h, a1h)
    return peak >= 0.0 and 0.5 * mass * peak * peak >= (1.0 - CANDIDATE_MARGIN) * ke_max


@jit
def track_peaks(ig, n, pk, t_new, h):
    """Continuous-time KE maxima, KE_b = m_b v_b^2 / 2, of the tracked bodies, first part:
    the maxima before the step are kept in *_prev, the KE at the step's end counts. Returns
    how many bodies may peak inside the step (peak_candidate), for refine_peaks."""
    x, x_old, f, K = ig.x, ig.x_old, ig.f, ig.K
    ke_max, t_at_max, masses = pk.ke_max, pk.t_at_max, pk.masses
    ke_max_prev, t_at_max_prev = pk.ke_max_prev, pk.t_at_max_prev
    nv = velocity_offset(n)
    n_candidates = 0
    for b in range(pk.lo, pk.hi):
        ke_max_prev[b] = ke_max[b]
        t_at_max_prev[b] = t_at_max[b]
        mass = masses[b]
        j = nv + b
        v1 = x[j]
        ke1 = 0.5 * mass * v1 * v1
        if ke1 > ke_max[b]:
            ke_max[b] = ke1
            t_at_max[b] = t_new
        if peak_candidate(x_old[j], v1, h * K[0, j], h * f[j], mass, ke_max[b]):
            n_candidates += 1
    return n_candidates


@jit
def refine_peaks(ig, p, n, xs, pk, t, h):
    """Continuous-time KE maxima, second part: for each candidate body, max |v_b| on the
    step's 7th-order interpolant (built once, build_dense; xs: scratch), refined by
    interval_peak."""
    x, x_old, f, K = ig.x, ig.x_old, ig.f, ig.K
    ke_max, t_at_max, masses = pk.ke_max, pk.t_at_max, pk.masses
    nv = velocity_offset(n)
    for b in range(pk.lo, pk.hi):
        mass = masses[b]
        j = nv + b
        if peak_candidate(x_old[j], x[j], h * K[0, j], h * f[j], mass, ke_max[b]):
            build_dense(ig, p, n, xs)
            vpk, th = interval_peak(ig.F, x_old, j, 1.0)
            kepk = 0.5 * mass * vpk * vpk
            if kepk > ke_max[b]:
                ke_max[b] = kepk
                t_at_max[b] = t + th * h


@jit
def record_outputs(ig, p, n, xs, out, t, t_new, h):
    """Write the interpolated state at every requested time t_out[k] <= t_new (from
    out.pos[0] on) into y_out[k]: x(t + theta h) on the step's 7th-order interpolant."""
    t_out, y_out = out.t_out, out.y_out
    k = out.pos[0]
    while k < t_out.size and t_out[k] <= t_new:
        build_dense(ig, p, n, xs)
        th = (t_out[k] - t) / h
        for jj in range(ig.x.size):
            y_out[k, jj] = dense_value(ig.F, ig.x_old, jj, th)
        k += 1
    out.pos[0] = k
