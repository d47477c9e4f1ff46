"""MATLAB's ode45 in numpy (harness/reference/ode45.py): step-size control checked by hand, the
max-norm error test against SciPy's RMS norm, accuracy, the Refine output and the impact
chain."""
import math
import warnings
from fractions import Fraction as Fr

import numpy as np
import pytest
from scipy.integrate import RK45

from harness.reference.ode45 import BI, ntrp45, ode45, ode45_ke_ratio, simulate_ode45

# Dormand-Prince 5(4) written out again, as fractions, for the closed-form checks below.
A_DP = [[], [Fr(1, 5)], [Fr(3, 40), Fr(9, 40)], [Fr(44, 45), Fr(-56, 15), Fr(32, 9)],
        [Fr(19372, 6561), Fr(-25360, 2187), Fr(64448, 6561), Fr(-212, 729)],
        [Fr(9017, 3168), Fr(-355, 33), Fr(46732, 5247), Fr(49, 176), Fr(-5103, 18656)],
        [Fr(35, 384), 0, Fr(500, 1113), Fr(125, 192), Fr(-2187, 6784), Fr(11, 84)]]
E_DP = [Fr(71, 57600), 0, Fr(-71, 16695), Fr(71, 1920), Fr(-17253, 339200), Fr(22, 525),
        Fr(-1, 40)]


def _stage_polynomials():
    """For y' = lambda y every stage is f_i = lambda y P_i(z), z = h lambda, with
    P_1 = 1, P_i = 1 + z sum_j a_ij P_j; P_7 = R, the stability function (FSAL row = b).
    Returns R and the error polynomial Q = sum_i e_i P_i as coefficient lists (z^0 first)."""
    def add(p, q):
        n = max(len(p), len(q))
        return [(p[i] if i < len(p) else 0) + (q[i] if i < len(q) else 0) for i in range(n)]
    polys = [[Fr(1)]]
    for row in A_DP[1:]:
        s = [Fr(0)]
        for aij, p in zip(row, polys):
            s = add(s, [aij * c for c in p])
        polys.append(add([Fr(1)], [Fr(0)] + s))
    q = [Fr(0)]
    for ei, p in zip(E_DP, polys):
        q = add(q, [ei * c for c in p])
    return polys[6], q


R_POLY, Q_POLY = _stage_polynomials()


def test_closed_form_of_the_pair():
    # R = the Taylor polynomial of e^z to z^5 plus z^6/600; Q starts at z^4 (4th-order embedded)
    assert R_POLY == [1, 1, Fr(1, 2), Fr(1, 6), Fr(1, 24), Fr(1, 120), Fr(1, 600)]
    assert Q_POLY == [0, 0, 0, 0, Fr(-97, 120000), Fr(13, 40000), Fr(-1, 24000)]


def _err_decay(h):
    """ode45's err for y' = -y on a step of size h from y > 0 while the threshold does not bind:
    err = h |y Q(-h)| / max(|y|, |y R(-h)|) = h |Q(-h)| / max(1, |R(-h)|), with
    |Q(-h)| = h^4 (97/120000 + 13/40000 h + h^2/24000)."""
    r = sum(float(c) * (-h) ** k for k, c in enumerate(R_POLY))
    return h ** 5 * (97 / 120000 + 13 / 40000 * h + h * h / 24000) / max(1.0, abs(r))


def _emulate_decay(tf, rtol=1e-3, atol=1e-6, first_step=None):
    """ode45's step sequence for y' = -y, y(0) = 1 on [0, tf] from the closed forms R, Q
    (no Runge-Kutta stages) and the controller rules of ode45.m. Returns (steps, n_failed)."""
    R = [float(c) for c in R_POLY]
    Q = [float(c) for c in Q_POLY]
    thr, hmax, hmin_of = atol / rtol, 0.1 * tf, lambda t: 16 * np.spacing(t)
    t, y = 0.0, 1.0
    if first_step is None:
        absh = min(hmax, tf)
        rh = (1.0 / max(1.0, thr)) / (0.8 * rtol ** 0.2)
        absh = max(1 / rh if absh * rh > 1 else absh, hmin_of(t))
    else:
        absh = first_step
    steps, n_failed, done = [], 0, False
    while not done:
        hmin = hmin_of(t)
        absh = min(hmax, max(hmin, absh))
        h = absh
        if 1.1 * absh >= tf - t:
            h, absh, done = tf - t, tf - t, True
        nofailed = True
        while True:
            z = -h
            ynew = y * sum(c * z ** k for k, c in enumerate(R))
            err = absh * abs(y * sum(c * z ** k for k, c in enumerate(Q))) / max(abs(y), abs(ynew),
                                                                                thr)
            if err <= rtol:
                break
            n_failed += 1
            absh = absh * max(0.1, 0.8 * (rtol / err) ** 0.2) if nofailed else 0.5 * absh
            nofailed, h, done = False, absh, False
        steps.append(h)
        if done:
            break
        if nofailed:
            temp = 1.25 * (err / rtol) ** 0.2
            absh = absh / temp if temp > 0.2 else 5 * absh
        t, y = t + h, ynew
    return np.array(steps), n_failed


def test_initial_step_and_first_steps_by_hand():
    # y' = -y, y(0) = 1 on [0, 100]: hmax = 10, threshold = 1e-3, |f0| / max(|y0|, thr) = 1,
    # so rh = 1 / (0.8 rtol^(1/5)) and absh * rh = 10 rh > 1: h0 = 0.8 rtol^(1/5) = 0.20095.
    sol = ode45(lambda t, y: -y, (0.0, 100.0), [1.0])
    h = np.diff(sol.t_steps)
    h0 = 0.8 * 1e-3 ** 0.2
    assert h[0] == pytest.approx(h0, rel=1e-14)
    assert h0 == pytest.approx(0.2009509145, rel=1e-9)
    # accepted without failure: h_{k+1} = h_k / (1.25 (err_k / rtol)^(1/5))
    h1 = h0 / (1.25 * (_err_decay(h0) / 1e-3) ** 0.2)
    h2 = h1 / (1.25 * (_err_decay(h1) / 1e-3) ** 0.2)
    # err(h0) = 2.87e-7 -> h1 = 0.82159; err(h1) = 4.1e-4 makes temp > 1: h2 = 0.78440 < h1
    assert (h1, h2) == pytest.approx((0.82159, 0.78440), abs=1e-5)
    np.testing.assert_allclose(h[1:3], [h1, h2], rtol=1e-12)
    # the whole run against the closed-form emulation: same steps, same rejections (they come
    # where the steps reach DP5's stability boundary, once y is below the threshold)
    steps, n_failed = _emulate_decay(100.0)
    assert sol.n_steps == len(steps) and sol.n_failed == n_failed > 0
    np.testing.assert_allclose(h, steps, rtol=1e-9)
    assert sol.t_steps[-1] == 100.0
    assert sol.nfev == 1 + 6 * (sol.n_steps + sol.n_failed)
    assert sol.success


def test_rejections_by_hand():
    # first_step 10 on y' = -y, y(0) = 1 (hmax = 10). DP5 is unstable there: y_new = R(-10) =
    # 1124.3, so the error is weighted by |y_new|: err = 10 |Q(-10)| / 1124.3 = 822.5 / 1124.3
    # = 0.7315 > rtol. First failure: absh = 10 max(0.1, 0.8 (rtol/err)^(1/5)) = 2.1392;
    # err(2.1392) = 0.0759 > rtol, second failure: halve to 1.0696; err = 1.68e-3 > rtol,
    # halve again to 0.5348; err = 4.35e-5: accepted after 3 failures. No increase after a
    # step with failures (the next step is 0.5348 again), then the usual increase.
    assert 10 * abs(sum(float(c) * (-10.0) ** k for k, c in enumerate(Q_POLY))) == \
        pytest.approx(822.5)
    tries = [10.0]
    tries.append(10.0 * max(0.1, 0.8 * (1e-3 / _err_decay(10.0)) ** 0.2))
    tries += [tries[-1] / 2, tries[-1] / 4]
    errs = [_err_decay(h) for h in tries]
    np.testing.assert_allclose(tries, [10.0, 2.13915, 1.06958, 0.534788], rtol=1e-5)
    np.testing.assert_allclose(errs, [0.73154, 0.075889, 1.68479e-3, 4.34831e-5], rtol=1e-4)
    sol = ode45(lambda t, y: -y, (0.0, 100.0), [1.0], first_step=10.0, refine=1)
    h = np.diff(sol.t_steps)
    h2 = tries[3] / (1.25 * (errs[3] / 1e-3) ** 0.2)
    np.testing.assert_allclose(h[:3], [tries[3], tries[3], h2], rtol=1e-12)
    assert h2 == pytest.approx(0.80095, abs=1e-5)
    assert sol.nfev == 1 + 6 * (sol.n_steps + sol.n_failed)
    steps, n_failed = _emulate_decay(100.0, first_step=10.0)
    assert n_failed >= 3 and sol.n_failed == n_failed
    np.testing.assert_allclose(h, steps, rtol=1e-9)


def test_last_step_stretched_to_tf():
    # 1.1 absh >= tf - t: the step ends exactly at tf (no sliver step)
    sol = ode45(lambda t, y: -y, (0.0, 1.0), [1.0], refine=1)
    assert sol.t_steps[-1] == 1.0
    h = np.diff(sol.t_steps)
    assert np.all(h <= 0.1 * 1.1 + 1e-15)      # hmax = 0.1 |tf - t0|
    assert h[-1] > 0.09


@pytest.mark.parametrize("n_quiet", [0, 99])
def test_max_norm_rejects_what_scipy_rms_norm_accepts(n_quiet):
    # y_0' = -y_0 and n_quiet components with y' = 0 (no error), all starting at 1. A first step
    # of 1 has err = 1.175e-3 in component 0: ode45's max norm rejects it (err > rtol = 1e-3).
    # SciPy's RMS norm divides by sqrt(1 + n_quiet): with 99 quiet components 0.117 < 1 and
    # RK45 accepts the step; alone (n_quiet = 0) it rejects it too (1.17 > 1).
    def fun(t, y):
        d = np.zeros_like(y)
        d[0] = -y[0]
        return d
    y0 = np.ones(1 + n_quiet)
    sol = ode45(fun, (0.0, 100.0), y0, first_step=1.0)
    assert sol.n_failed >= 1
    assert sol.t_steps[1] == pytest.approx(0.8 * (1e-3 / (141 / 120000)) ** 0.2, rel=1e-12)
    sp = RK45(fun, 0.0, y0, 100.0, rtol=1e-3, atol=1e-6, first_step=1.0)
    sp.step()
    if n_quiet:
        assert sp.t == 1.0                      # accepted at the first try
    else:
        assert sp.t < 1.0


def test_exponential_decay_accuracy():
    # rtol 1e-6 (atol 1e-12: relative control throughout): relative global error ~ rtol
    sol = ode45(lambda t, y: -y, (0.0, 5.0), [1.0], rtol=1e-6, atol=1e-12)
    rel = np.abs(sol.y[0] / np.exp(-sol.t) - 1)
    assert rel.max() < 1e-6
    # error proportional to the tolerance: 100x tighter rtol, 30..300x smaller error
    tight = ode45(lambda t, y: -y, (0.0, 5.0), [1.0], rtol=1e-8, atol=1e-14)
    ratio = rel.max() / np.abs(tight.y[0] / np.exp(-tight.t) - 1).max()
    assert 30 < ratio < 300
    # steps scale as rtol^(-1/5): 100^(1/5) = 2.5
    assert 2.0 < tight.n_steps / sol.n_steps < 3.2


def test_fifth_order_at_fixed_steps():
    # with hmax well below what the tolerance allows, every step is hmax: the global error at
    # the step ends falls as h^5 (local extrapolation: the 5th-order solution is propagated)
    errs = []
    for hmax in (0.2, 0.1):
        sol = ode45(lambda t, y: -y, (0.0, 2.0), [1.0], rtol=1e-3, atol=1e-6, hmax=hmax)
        assert np.allclose(np.diff(sol.t_steps), hmax, rtol=1e-9)
        errs.append(abs(sol.y_steps[0, -1] - math.exp(-2.0)))
    assert 2 ** 4.7 < errs[0] / errs[1] < 2 ** 5.3


def test_harmonic_oscillator_accuracy():
    # y'' = -y: (cos t, -sin t) on [0, 10] at rtol 1e-6 (MATLAB's atol 1e-6)
    def fun(t, y):
        return np.array([y[1], -y[0]])
    sol = ode45(fun, (0.0, 10.0), [1.0, 0.0], rtol=1e-6)
    exact = np.vstack((np.cos(sol.t), -np.sin(sol.t)))
    assert np.abs(sol.y - exact).max() < 1e-5
    tight = ode45(fun, (0.0, 10.0), [1.0, 0.0], rtol=1e-9, atol=1e-12)
    exact = np.vstack((np.cos(tight.t), -np.sin(tight.t)))
    assert np.abs(tight.y - exact).max() < 1e-8


def test_refine_output_points():
    def fun(t, y):
        return np.array([y[1], -y[0]])
    sol = ode45(fun, (0.0, 10.0), [1.0, 0.0], rtol=1e-6)
    assert sol.refine == 4 and sol.t.size == 1 + 4 * sol.n_steps
    np.testing.assert_array_equal(sol.t[::4], sol.t_steps)
    # interior points at s = 1/4, 1/2, 3/4 of every step
    ts = sol.t_steps
    for j, s in enumerate((0.25, 0.5, 0.75), start=1):
        np.testing.assert_allclose(sol.t[j::4], ts[:-1] + s * np.diff(ts), rtol=0, atol=1e-15)
    exact = np.vstack((np.cos(sol.t), -np.sin(sol.t)))
    interior = np.ones(sol.t.size, bool)
    interior[::4] = False
    err_ends = np.abs(sol.y - exact)[:, ~interior].max()
    err_int = np.abs(sol.y - exact)[:, interior].max()
    assert err_int < 2e-5 and err_int < 20 * err_ends
    one = ode45(fun, (0.0, 10.0), [1.0, 0.0], rtol=1e-6, refine=1)
    assert one.t.size == one.n_steps + 1
    np.testing.assert_array_equal(one.t, sol.t_steps)
    np.testing.assert_array_equal(one.y, sol.y_steps)


def test_interpolant_order_four():
    # halving fixed steps shrinks the interpolation error at s = 1/2 by ~2^5 (local O(h^5))
    errs = []
    for hmax in (0.2, 0.1):
        sol = ode45(lambda t, y: -y, (0.0, 2.0), [1.0], hmax=hmax)
        mid = sol.t[2::4]
        errs.append(np.abs(sol.y[0, 2::4] - np.exp(-mid)).max())
    assert errs[0] / errs[1] > 2 ** 4


def test_ntrp45_end_points():
    # BI's rows sum to ode45's b (s = 1 gives y_new); its first column is (1, 0, ..., 0):
    # the derivative at s = 0 is f_1
    b = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
    np.testing.assert_allclose(BI.sum(axis=1), b, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(BI[:, 0], [1, 0, 0, 0, 0, 0, 0])
    rng = np.random.default_rng(1)
    F, y, h = rng.normal(size=(3, 7)), rng.normal(size=3), 0.3
    np.testing.assert_allclose(ntrp45([0.0, 1.0], y, h, F),
                               np.column_stack((y, y + h * F @ b)), rtol=1e-14)


def test_rtol_floor_and_failure_warning():
    with pytest.warns(UserWarning, match="RelTol has been increased"):
        ode45(lambda t, y: -y, (0.0, 1.0), [1.0], rtol=1e-16)
    # y' = y^2, y(0) = 1 blows up at t = 1: ode45 stops with its tolerance warning
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.warns(UserWarning, match="Unable to meet integration tolerances"):
            sol = ode45(lambda t, y: y * y, (0.0, 2.0), [1.0])
    assert not sol.success and 0.99 < sol.t[-1] < 1.0
    with pytest.raises(ValueError):
        ode45(lambda t, y: -y, (0.0, 0.5, 1.0), [1.0])


def test_backward_integration():
    sol = ode45(lambda t, y: -y, (1.0, 0.0), [math.exp(-1.0)], rtol=1e-6, atol=1e-12)
    assert sol.t_steps[-1] == 0.0 and np.all(np.diff(sol.t) < 0)
    assert sol.y[0, -1] == pytest.approx(1.0, rel=1e-5)


# --- the chain ---------------------------------------------------------------------------------

def _paper_kw(eta=0.0):
    from bistable_absorber import UNDAMPED
    p = UNDAMPED.with_(eta_Ns_per_m=eta)
    return p, {"eta": eta, "n_layers": p.n_layers, "b1": p.b1_N_per_m, "b2": p.b2_N_per_m2,
               "b3": p.b3_N_per_m3, "k_lin": p.k_lin_N_per_m, "m": p.m_kg,
               "K_c": p.K_c_N_per_m1p5}


def test_chain_nominal_finishes():
    # M0, V0, undamped at MATLAB's defaults. The value itself is not stable at this tolerance:
    # measured, V * (1 + k 1e-12), k = -10..10, gives ratios from 7.2 to 29.7 (median 20.4);
    # only its finiteness and the energy meter's ~1e-3 are asserted.
    from harness.reference.scipy_reference import reference_ke_ratio
    p, kw = _paper_kw()
    r = ode45_ke_ratio(p.M0_kg, p.V0_m_per_s, **kw)
    assert math.isfinite(r["ke_ratio"]) and r["ke_ratio"] > 1
    assert 0 < r["energy_error"] < 1e-2
    assert r["method"] == "ode45" and r["rtol"] == 1e-3
    keys = set(reference_ke_ratio(p.M0_kg, 0.0, n_layers=4, rtol=1e-6))
    assert keys <= set(r)
    assert r["ke_mid_max_bistable"] >= r["ke_mid_max_bistable_step_ends"]


@pytest.mark.parametrize("eta, expected", [(0.0, 0.08646), (0.164, 0.2414)])
def test_chain_fig3a_fig5a(eta, expected):
    # Fig. 3a / 5a cell (M/M0 = 0.1, V/V0 = 10^0.75): measured 0.086457 / 0.24140, the same to
    # 5 digits for V * (1 + k 1e-12), k = -3..3, and matching an independent implementation
    p, kw = _paper_kw(eta)
    r = ode45_ke_ratio(0.1 * p.M0_kg, 10 ** 0.75 * p.V0_m_per_s, **kw)
    assert r["ke_ratio"] == pytest.approx(expected, rel=2e-4)
    assert r["energy_error"] < 1e-2


def test_chain_zero_velocity_and_rejected_keys():
    p, _ = _paper_kw()
    out = simulate_ode45(p.M0_kg, 0.0, n_layers=4)
    assert out["ke_max"] == 0.0 and out["energy_error"] == 0.0
    with pytest.raises(ValueError):
        ode45_ke_ratio(p.M0_kg, p.V0_m_per_s, material="linear")


def test_dissipation_left_out_of_the_norm():
    # the D state (eta > 0) is a quadrature: by default it does not steer the steps, so the
    # mechanical state is integrated on the same steps with or without it
    p, kw = _paper_kw(0.164)
    kw["n_layers"] = 10
    a = simulate_ode45(0.1 * p.M0_kg, p.V0_m_per_s, keep_solution=True, **kw)
    assert a["n_steps"] > 0
    from harness.reference.scipy_reference import _Chain
    ch = _Chain(10, p.m_kg, 0.1 * p.M0_kg, p.K_c_N_per_m1p5, 0.164, p.b1_N_per_m,
                p.b2_N_per_m2, p.b3_N_per_m3)
    z0 = np.zeros(ch.size - 1)
    z0[-1] = -p.V0_m_per_s
    duration = 1.2 * 10 * math.sqrt(p.m_kg / p.b1_N_per_m)
    mech = ode45(lambda t, z: ch.rhs(t, np.append(z, 0.0))[:-1], (0.0, duration), z0)
    np.testing.assert_array_equal(mech.t, a["t"])
    np.testing.assert_array_equal(mech.y, a["z"][:-1])
