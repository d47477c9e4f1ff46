"""System-level co-simulation (issue 6): absorber FMU + drop-carriage FMU against one ODE.

Runs that step the absorber FMU go through ``python -m harness cosim`` in a subprocess with a
timeout: a fault in the FMU's integrator then fails a test instead of hanging the session,
and each FMU library is loaded once per process.
"""
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from harness import cosim
from harness.hosts.fmpy_host import Fmi2Status, shared_host

ROOT = Path(__file__).resolve().parents[3]
TARGET = 1e-3


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return cosim.build_fmus(tmp_path_factory.mktemp("cosim_fmus"))


@pytest.fixture(scope="module")
def reference():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return cosim.monolithic(cosim.Scenario())


def _cli(fmus, out, *args, timeout=240):
    absorber, carriage = fmus
    cmd = [sys.executable, "-m", "harness", "cosim", "--json", "--absorber-fmu", str(absorber),
           "--carriage-fmu", str(carriage), "--out", str(out), *map(str, args)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_both_fmus_pass_fmpy_validation(fmus):
    for path in fmus:
        assert validate_fmu(str(path)) == [], path


def test_ports_units_and_causality(fmus):
    absorber, carriage = (read_model_description(str(p)) for p in fmus)
    a = {v.name: v for v in absorber.modelVariables}
    c = {v.name: v for v in carriage.modelVariables}
    assert (a["F_ext"].causality, a["F_ext"].unit) == ("input", "N")
    for name, unit in (("y_impactor", "m"), ("v_impactor", "m/s"), ("contact_force", "N"),
                       ("KE_mid_max", "J")):
        assert (a[name].causality, a[name].unit) == ("output", unit)
    for name, unit in (("y_striker", "m"), ("v_striker", "m/s")):
        assert (c[name].causality, c[name].unit) == ("input", unit)
    for name, unit in (("F_striker", "N"), ("y_carriage", "m"), ("v_carriage", "m/s")):
        assert (c[name].causality, c[name].unit) == ("output", unit)
    assert carriage.coSimulation.canGetAndSetFMUstate and carriage.coSimulation.canSerializeFMUstate
    # F_striker feeds through from the striker inputs; the absorber's outputs do not depend
    # directly on F_ext: the loop has no algebraic part
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in carriage.outputs}
    assert deps["F_striker"] == {"y_striker", "v_striker"}
    assert deps["y_carriage"] == set()
    assert all(not u.dependencies for u in absorber.outputs)


def test_carriage_is_exact_discards_long_steps_and_restores_state(fmus):
    from scipy.linalg import expm
    c = shared_host(fmus[1], "carriage")
    Mc, k, cs, g, M, V = 0.15, 2e4, 4.0, 9.81, 0.05, 5.0
    c.start(0.0, 1.0, reals={"Mc": Mc, "k_s": k, "c_s": cs, "g": g, "M_striker": M, "V": V,
                             "max_step_size": 1e-3})
    assert c.get("F_striker")[0] == pytest.approx(-M * g)   # suspension at rest at t = 0
    ys, vs = -2e-3, -4.0
    c.set(y_striker=ys, v_striker=vs)
    state = c.get_state()
    z, t = np.array([0.0, -V, 1.0]), 0.0
    A = np.array([[0, 1, 0], [-k / Mc, -cs / Mc, (k * ys + cs * vs) / Mc - g], [0, 0, 0]])
    for h in (1e-6, 3e-4, 1e-3, 7e-5):
        assert c.do_step(t, h) == Fmi2Status.OK
        z, t = expm(A * h) @ z, t + h
        yc, vc = c.get("y_carriage", "v_carriage")
        assert yc == pytest.approx(z[0], rel=1e-12, abs=1e-15)
        assert vc == pytest.approx(z[1], rel=1e-12)
        assert c.get("F_striker")[0] == pytest.approx(k * (z[0] - ys) + cs * (z[1] - vs) - M * g,
                                                      rel=1e-11)
    assert c.do_step(t, 2e-3) == Fmi2Status.Discard  # longer than max_step_size
    assert any("discarded" in m for _, m in c.messages)
    end = c.get("y_carriage", "v_carriage")
    blob = c.fmu.serializeFMUstate(c.get_state())
    c.set_state(state)                           # back to t = 0, replay: bit-identical
    for tt, h in ((0.0, 1e-6), (1e-6, 3e-4), (3.01e-4, 1e-3), (1.301e-3, 7e-5)):
        assert c.do_step(tt, h) == Fmi2Status.OK
    assert c.get("y_carriage", "v_carriage") == end
    c.set_state(state)
    c.set_state(c.fmu.deSerializeFMUstate(blob))  # serialised state round trip
    assert c.get("y_carriage", "v_carriage") == end
    c.free_state(state)


def test_carriage_refuses_a_bad_parameter_with_fmi2error_and_stays_usable(fmus):
    from fmpy.fmi1 import FMICallException
    c = shared_host(fmus[1], "carriage-bad-input")
    c.fmu.reset()  # the harness may hand out an instance already in use
    c.messages.clear()
    with pytest.raises(FMICallException) as err:
        c.fmu.setReal([c.vr["Mc"]], [-1.0])
    assert err.value.status == Fmi2Status.Error  # through the status shim
    assert any(status == Fmi2Status.Error and "Mc" in m and "invalid" in m for status, m in c.messages), c.messages
    c.start(0.0, 1.0, reals={"Mc": 0.15})
    assert c.do_step(0.0, 1e-4) == Fmi2Status.OK


def test_monolithic_reference_conserves_energy_and_is_converged():
    """The independent one-ODE solution: energy is conserved without damping and gravity, and
    the compared quantities agree between rtol 1e-11 and 1e-12."""
    sc = cosim.Scenario(c_s=0.0, g=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = cosim.monolithic(sc, rtol=1e-12)
        r11 = cosim.monolithic(sc, rtol=1e-11)
    s = cosim._System(sc)
    z, n = r["final_state"], s.n
    y, v = z[: n + 2], z[n + 2:]
    u = np.diff(y[:n], prepend=0.0)
    pot = np.sum(((s.b3 / 4 * u + s.b2 / 3) * u + s.b1 / 2) * u * u)
    d = max(y[n - 1] - y[n], 0.0)
    energy = (0.5 * np.sum(s.mass * v ** 2) + pot + 0.4 * s.K_c * d ** 2.5
              + 0.5 * sc.k_s * (y[n + 1] - y[n]) ** 2)
    e0 = 0.5 * (sc.M + sc.Mc) * sc.V ** 2
    assert abs(energy / e0 - 1) < 1e-8
    for q in cosim.QUANTITIES:
        assert r11[q] == pytest.approx(r[q], rel=1e-7)


def test_cosim_agrees_with_monolithic_at_the_recommended_step(fmus, reference, tmp_path):
    res = _cli(fmus, tmp_path, "--step", cosim.RECOMMENDED_STEP_S, "--method", cosim.DEFAULT_METHOD,
               "--no-reference")
    for q in cosim.QUANTITIES:
        assert abs(res[q] / reference[q] - 1) < TARGET, (q, res[q], reference[q])
    assert res["rollbacks"] == 0 and res["diverged_at"] is None
    assert res["energy_error"] < 1e-6   # the absorber's own balance, F_ext work included


def test_discarded_steps_roll_back_exactly(fmus, tmp_path):
    """A carriage that refuses steps > 1e-4 s under a master stepping 2e-4 s: every step is
    discarded, both FMUs are rolled back and the step is redone as two halves. The result is
    the run at 1e-4 s without any rollback, to rounding (the communication points are
    t + 1e-4 and (k + 1) 2e-4 instead of (j + 1) 1e-4: they differ in the last bit)."""
    plain = _cli(fmus, tmp_path / "a", "--step", 1e-4, "--no-reference")
    rolled = _cli(fmus, tmp_path / "b", "--step", 2e-4, "--carriage-max-step", 1e-4,
                  "--no-reference")
    assert plain["rollbacks"] == 0
    assert rolled["discards"] == rolled["rollbacks"] > 0
    assert rolled["steps"] == plain["steps"]
    for q in ("peak_contact_force", "ke_mid_max"):
        assert rolled[q] == pytest.approx(plain[q], rel=1e-12, abs=1e-18), q
    # the time of a maximum is ill-conditioned (a flat top: a relative change e of the value
    # moves it by ~sqrt(e)); measured 1.1e-10 apart with the compensated state update
    assert rolled["t_ke_mid_max"] == pytest.approx(plain["t_ke_mid_max"], rel=1e-9)


def test_force_change_control_rolls_back_and_halves(fmus, tmp_path, reference):
    res = _cli(fmus, tmp_path, "--step", 1e-4, "--max-force-change", 2.0, "--no-reference")
    assert res["force_rejections"] > 0
    plain_err = 1.6e-2   # KE error of Jacobi at H = 1e-4 without control (docs/cosim.md)
    assert abs(res["ke_mid_max"] / reference["ke_mid_max"] - 1) < plain_err


def test_command_is_registered():
    from harness.cli import build_parser
    args = build_parser().parse_args(["cosim", "--step", "1e-5", "--method", "gauss-seidel"])
    assert args.func is cosim._cmd_cosim and args.step == 1e-5 and args.method == "gauss-seidel"


@pytest.mark.slow
def test_error_falls_with_the_step_and_large_steps_are_unstable(fmus, tmp_path):
    study_path = tmp_path / "cosim_error_vs_step.json"
    absorber, carriage = fmus
    cmd = [sys.executable, "-m", "harness", "cosim", "--sweep", "--steps", "3e-3,1e-4,1e-5",
           "--absorber-fmu", str(absorber), "--carriage-fmu", str(carriage), "--out", str(tmp_path)]
    subprocess.run(cmd, cwd=ROOT, check=True, timeout=600, capture_output=True)
    study = json.loads(study_path.read_text())
    for label, _, _ in cosim.SCHEMES:
        rows = {r["H"]: r for r in study["rows"] if r["scheme"] == label}
        assert rows[3e-3]["unstable"]
        for q in cosim.QUANTITIES:
            e = [abs(rows[h][f"rel_err_{q}"]) for h in (1e-4, 1e-5)]
            assert e[1] < e[0] / 3       # first order: ~10x per decade
    assert (tmp_path / "cosim_error_vs_step.png").exists()
