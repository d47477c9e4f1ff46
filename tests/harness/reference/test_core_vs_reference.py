"""The compiled core against the independent solve_ivp reference
(harness/reference/scipy_reference.py).

Both integrate the same chain (docs/model.md) with DOP853 and both end their steps where the
contact opens or closes, but the code is separate: the core's right-hand side, step control,
contact-crossing and peak finding are numba code in fmu_src/; the reference is scipy's
solve_ivp restarted at every contact change, with its own right-hand side and parameters (it
takes its defaults from docs/model.md, not from the core). So agreement to 1e-6 in max KE at layer
N/2 means both implement the same physics: any real difference in either (a sign, a factor, a
missed contact, a wrong peak) moves the result by far more than 1e-6.

The check only means something where both solvers have converged, so every case below was
measured first: each solver at the test's rtol and at a 10x tighter one ("self"), and the
condition at V (1 + 1e-9) ("pert"; a smooth cell moves by 2e-9 since KE ~ V^2). Measured with
the core's and the reference's defaults, N = 100, duration 1.2 tau_l; walls on a shared 2-core
machine. Relative numbers are value / other - 1.

Conditions (M/M0, V/V0 as decades): the four corners of the paper's sweep (10^-1 and 10^0.75
on both axes), the nominal (M0, V0) and the sweep's centre (10^-0.125, 10^-0.125).

Sensitive cells, where the 1e-6 check is not used:
* centre, undamped, bistable is chaotic: pert = -2.2e-2. Both solvers do converge on the one
  trajectory (at rtol 1e-14 / core 1e-15 they agree to 2.6e-5) but slowly; checked at rtol
  1e-13 to 1e-3 (measured 1.5e-4), 20x inside what a 1e-9 change of V does.
* corner 10^0.75 / 10^0.75, undamped, bistable: pert = -1e-4; the reference changes by
  8.6e-6 from rtol 1e-13 to 1e-14. Checked at rtol 1e-14 to 1e-5 (measured 1.5e-6). Slow.
* nominal, damped, bistable: pert = -4.7e-4; the reference changes by 1.8e-6 from rtol 1e-13
  to 1e-14. Checked at rtol 1e-14 to 2e-6 (measured 3.6e-7). Slow.
scipy raises rtol < 2.2e-14 to 2.2e-14, so the reference's "1e-14" is 2.2e-14 (atol stays
1e-14 times its scales) and it has no 10x tighter run there.
"""
import pytest

from bistable_absorber import UNDAMPED
from bistable_absorber.scene import run_scene
from harness.reference.scipy_reference import simulate_reference

M0, V0 = UNDAMPED.M0_kg, UNDAMPED.V0_m_per_s
ETA = 0.164
LO, HI, C = -1.0, 0.75, -0.125        # decades of M/M0 and V/V0

# scipy warns when it raises rtol 1e-14 to 2.2e-14 (the reference at its tightest)
pytestmark = pytest.mark.filterwarnings("ignore:At least one element of `rtol` is too small")


def _mv(lm, lv):
    return M0 * 10.0 ** lm, V0 * 10.0 ** lv


def core_ke(lm, lv, eta, material, rtol, dv=0.0):
    M, V = _mv(lm, lv)
    return run_scene(M, V * (1.0 + dv), material, eta_Ns_per_m=eta, rtol=rtol,
                     outputs=("ke_mid_max",)).ke_mid_max_J


def ref_ke(lm, lv, eta, material, rtol):
    M, V = _mv(lm, lv)
    r = simulate_reference(M, V, material=material, eta=eta, rtol=rtol)
    return float(r.ke_max[0])


def rel(a, b):
    return a / b - 1.0


# (lm, lv, eta, material, rtol). Comment: measured core, reference, reference/core - 1,
# core self, reference self (each: at rtol vs at rtol/10), reference wall.
FAST = [
    pytest.param(LO, LO, 0.0, "bistable", 1e-11, id="Mlo-Vlo-undamped-bistable"),
    # 6.6491276e-05 both, +2.9e-11; self -3.5e-11, -2.9e-12; 0.3 s
    pytest.param(LO, LO, ETA, "linear", 1e-11, id="Mlo-Vlo-damped-linear"),
    # 8.4118406e-05 both, -4.7e-11; self -1.5e-10, -2.0e-10; 0.4 s
    pytest.param(LO, HI, ETA, "bistable", 1e-11, id="Mlo-Vhi-damped-bistable"),
    # 1.0861754e+00 both, -4.0e-10; self -1.5e-9, -1.9e-9; 0.7 s
    pytest.param(HI, LO, 0.0, "bistable", 1e-11, id="Mhi-Vlo-undamped-bistable"),
    # 8.3782431e-04 both, -2.1e-11; self -3.5e-11, -6.7e-11; 1.4 s
    pytest.param(HI, HI, ETA, "bistable", 1e-11, id="Mhi-Vhi-damped-bistable"),
    # 3.9675778e+00 both, -1.4e-10; self +2.1e-10, +1.9e-10; 3.1 s
    pytest.param(0.0, 0.0, 0.0, "bistable", 1e-14, id="nominal-undamped-bistable"),
    # 3.8630116e-03 / 3.8630113e-03 at rtol 1e-13, -7.8e-08; self +3.9e-8, -2.8e-8; 3.0 s.
    # With the compensated state update (dop853._combine_compensated) the core moved 1.55e-7
    # from 1e-13 to 1e-14 (another realisation of the same error level), so it is checked at
    # 1e-14 (reference: 2.2e-14, see above)
    # (pert -1.3e-5: sensitive, but both converge; at rtol 1e-12 they differ by 1.5e-6)
    pytest.param(C, C, ETA, "bistable", 1e-12, id="centre-damped-bistable"),
    # 3.2209294e-03 both, +8.1e-09; self +1.7e-8, +2.5e-8; 1.2 s (pert -6e-7)
    pytest.param(C, C, 0.0, "linear", 1e-11, id="centre-undamped-linear"),
    # 3.9840252e-02 both, +4.3e-11; self -2.9e-11, +5.9e-12; 1.2 s
]

SLOW = [
    pytest.param(LO, LO, 0.0, "linear", 1e-11, id="Mlo-Vlo-undamped-linear"),
    # -5.7e-11; self -1.6e-10, -2.1e-10
    pytest.param(LO, LO, ETA, "bistable", 1e-11, id="Mlo-Vlo-damped-bistable"),
    # +2.3e-11; self -4.6e-11, -1.9e-11
    pytest.param(LO, HI, 0.0, "bistable", 1e-11, id="Mlo-Vhi-undamped-bistable"),
    # -1.1e-10; self -1.1e-9, -1.3e-9
    pytest.param(LO, HI, 0.0, "linear", 1e-11, id="Mlo-Vhi-undamped-linear"),
    # -1.9e-10; self -1.8e-10, -3.8e-10
    pytest.param(LO, HI, ETA, "linear", 1e-11, id="Mlo-Vhi-damped-linear"),
    # -1.6e-10; self -1.7e-10, -3.3e-10
    pytest.param(HI, LO, 0.0, "linear", 1e-11, id="Mhi-Vlo-undamped-linear"),
    # -9.0e-11; self +6.0e-11, -2.9e-11
    pytest.param(HI, LO, ETA, "bistable", 1e-11, id="Mhi-Vlo-damped-bistable"),
    # +2.4e-11; self +4.5e-11, +5.7e-11
    pytest.param(HI, LO, ETA, "linear", 1e-11, id="Mhi-Vlo-damped-linear"),
    # +1.5e-10; self -7.5e-11, +7.8e-11
    pytest.param(HI, HI, 0.0, "linear", 1e-11, id="Mhi-Vhi-undamped-linear"),
    # +6.5e-11; self +3.3e-11, +9.9e-11
    pytest.param(HI, HI, ETA, "linear", 1e-11, id="Mhi-Vhi-damped-linear"),
    # -7.8e-11; self +1.2e-10, +4.0e-11
    pytest.param(0.0, 0.0, 0.0, "linear", 1e-14, id="nominal-undamped-linear"),
    # 8.0646224e-02 / 8.0646221e-02, -3.7e-08; core self +1.6e-8; reference: no tighter run
    # (see module docstring), it moved 3.6e-7 from rtol 1e-13 to 1e-14 (at 1e-13 the two
    # differ by 4.2e-7); 3.9 s
    pytest.param(0.0, 0.0, ETA, "linear", 1e-11, id="nominal-damped-linear"),
    # -1.9e-10; self +1.8e-10, -1.7e-11
    pytest.param(C, C, ETA, "linear", 1e-11, id="centre-damped-linear"),
    # -5.1e-11; self +5.2e-12, -5.1e-11
]


def _check_agreement(lm, lv, eta, material, rtol):
    c = core_ke(lm, lv, eta, material, rtol)
    r = ref_ke(lm, lv, eta, material, rtol)
    assert c > 0.0
    assert abs(rel(r, c)) <= 1e-6, f"core {c!r}, reference {r!r}, rel {rel(r, c):+.2e}"
    return c


@pytest.mark.parametrize("lm, lv, eta, material, rtol", FAST)
def test_core_matches_reference(lm, lv, eta, material, rtol):
    c = _check_agreement(lm, lv, eta, material, rtol)
    # The core is cheap: re-check here that it has converged at this rtol (measured <= 4e-8).
    c10 = core_ke(lm, lv, eta, material, rtol / 10)
    assert abs(rel(c, c10)) <= 1e-7, f"core self-convergence {rel(c, c10):+.2e}"


@pytest.mark.slow
@pytest.mark.parametrize("lm, lv, eta, material, rtol", SLOW)
def test_core_matches_reference_rest_of_matrix(lm, lv, eta, material, rtol):
    c = _check_agreement(lm, lv, eta, material, rtol)
    c10 = core_ke(lm, lv, eta, material, rtol / 10)
    assert abs(rel(c, c10)) <= 1e-7, f"core self-convergence {rel(c, c10):+.2e}"


@pytest.mark.slow
@pytest.mark.parametrize("lm, lv, eta, material, rtol", FAST)
def test_reference_converged_where_compared(lm, lv, eta, material, rtol):
    # the reference's half of "both converged" for the fast cases (measured <= 2.8e-8)
    r = ref_ke(lm, lv, eta, material, rtol)
    r10 = ref_ke(lm, lv, eta, material, rtol / 10)
    assert abs(rel(r, r10)) <= 1e-7, f"reference self-convergence {rel(r, r10):+.2e}"


def test_chaotic_cell_same_trajectory():
    # Centre, undamped, bistable. A 1e-9 relative change of V moves the core's max KE by
    # -2.2e-2 (measured at rtol 1e-13; 1e-14 the same), so a point value there is one sample
    # of a wide distribution. Yet at the same V both solvers follow the same trajectory:
    # measured core 2.8087318e-03, reference 2.8091492e-03 at rtol 1e-13 (+1.5e-4; core self
    # -5.7e-5, reference self +1.2e-4). A 1e-3 check is 20x inside the 1e-9 spread.
    lm, lv, rtol = C, C, 1e-13
    c = core_ke(lm, lv, 0.0, "bistable", rtol)
    c_pert = core_ke(lm, lv, 0.0, "bistable", rtol, dv=1e-9)
    assert abs(rel(c_pert, c)) > 5e-3          # it is chaotic: the loose check is honest
    r = ref_ke(lm, lv, 0.0, "bistable", rtol)
    assert abs(rel(r, c)) <= 1e-3, f"core {c!r}, reference {r!r}, rel {rel(r, c):+.2e}"


@pytest.mark.slow
@pytest.mark.parametrize("lm, lv, eta, tol", [
    pytest.param(HI, HI, 0.0, 1e-5, id="Mhi-Vhi-undamped"),   # measured -1.5e-6; pert -1e-4
    pytest.param(0.0, 0.0, ETA, 2e-6, id="nominal-damped"),   # measured +3.6e-7; pert -4.7e-4
])
def test_sensitive_bistable_cells_at_tightest_rtol(lm, lv, eta, tol):
    # see the module docstring: sensitive cells where the reference is still moving by
    # 1e-6..1e-5 per decade of rtol at scipy's tightest rtol (2.2e-14)
    c = core_ke(lm, lv, eta, "bistable", 1e-14)
    r = ref_ke(lm, lv, eta, "bistable", 1e-14)
    assert c > 0.0
    assert abs(rel(r, c)) <= tol, f"core {c!r}, reference {r!r}, rel {rel(r, c):+.2e}"
