"""The kinematic coupling port (issue 15): the drop-tower example in libcosim's fixed-step
master and in the project's, against the monolithic reference.

Runs that step the absorber go through ``python -m harness cosim`` (and libcosim through its
own fresh process, harness.cosim.libcosim_master), with a timeout.
"""
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from harness import cosim
from harness.hosts.fmpy_host import Fmi2Status, shared_host

ROOT = Path(__file__).resolve().parents[3]
TARGET = 1e-3


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return cosim.build_fmus(tmp_path_factory.mktemp("cosim_kinematic"), port_name="kinematic")


@pytest.fixture(scope="module")
def reference():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return cosim.monolithic(cosim.Scenario())


def _cli(fmus, out, *args, timeout=300):
    absorber, carriage = fmus
    cmd = [sys.executable, "-m", "harness", "cosim", "--json", "--port", "kinematic",
           "--absorber-fmu", str(absorber), "--carriage-fmu", str(carriage), "--out", str(out),
           "--no-reference", *map(str, args)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_kinematic_fmus_validate_and_declare_no_feedthrough(fmus):
    for path in fmus:
        assert validate_fmu(str(path)) == [], path
    absorber, carriage = (read_model_description(str(p)) for p in fmus)
    a = {v.name: v for v in absorber.modelVariables}
    c = {v.name: v for v in carriage.modelVariables}
    for name, unit in (("y_drive", "m"), ("v_drive", "m/s"), ("a_drive", "m/s2"), ("F_ext", "N")):
        assert (a[name].causality, a[name].unit) == ("input", unit)
    for name, unit in (("k_drive", "N/m"), ("c_drive", "N.s/m")):
        assert (a[name].causality, a[name].unit) == ("parameter", unit)
    for name, unit in (("F_drive", "N"), ("dF_drive", "N/s"), ("contact_force_max", "N")):
        assert (a[name].causality, a[name].unit) == ("output", unit)
    for name, unit in (("F_drive", "N"), ("dF_drive", "N/s")):
        assert (c[name].causality, c[name].unit) == ("input", unit)
    for name, unit in (("y_carriage", "m"), ("v_carriage", "m/s"), ("a_carriage", "m/s2")):
        assert (c[name].causality, c[name].unit) == ("output", unit)
    assert "k_s" not in c and "F_striker" not in c  # the suspension is the absorber's now
    # no output depends directly on an input: the master's order cannot matter
    assert all(not u.dependencies for u in absorber.outputs + carriage.outputs)
    for a_out, c_in in (("F_drive", "F_drive"), ("dF_drive", "dF_drive")):
        assert (a_out, c_in) in {(s[1], d[1]) for s, d in cosim.KINEMATIC.connections}


def test_kinematic_carriage_is_exact_for_a_linear_force(fmus):
    c = shared_host(fmus[1], "carriage-kinematic")
    Mc, g, V = 0.15, 9.81, 5.0
    c.start(0.0, 1.0, reals={"Mc": Mc, "g": g, "V": V, "F_drive": 3.0, "dF_drive": 0.0})
    assert c.get("a_carriage")[0] == pytest.approx(-3.0 / Mc - g)
    t, y, v = 0.0, 0.0, -V
    for f, df, h in ((3.0, 2e4, 1e-4), (-1.0, -5e3, 3e-3)):
        c.set(F_drive=f, dF_drive=df)
        assert c.do_step(t, h) == Fmi2Status.OK
        # Mc y'' = -(f + df tau) - Mc g, integrated by hand
        y += v * h - g * h * h / 2 - (f * h * h / 2 + df * h ** 3 / 6) / Mc
        v += -g * h - (f * h + df * h * h / 2) / Mc
        t += h
        yc, vc, ac = c.get("y_carriage", "v_carriage", "a_carriage")
        assert (yc, vc) == (pytest.approx(y, rel=1e-13), pytest.approx(v, rel=1e-13))
        assert ac == pytest.approx(-g - (f + df * h) / Mc, rel=1e-13)


def test_libcosim_kinematic_port_meets_the_bound_and_matches_the_project_master(
        fmus, reference, tmp_path):
    """Acceptance (issue 15): in libcosim at H = 1e-5 s both compared quantities within 1e-3
    of the monolithic reference (measured: ~3e-7; the force port's was +6.3e-3); and the same
    port in the project's master gives the same numbers: no output feeds through, so the
    masters' different set/get orders cannot matter."""
    lc = _cli(fmus, tmp_path / "lc", "--step", 1e-5, "--master", "libcosim")
    pr = _cli(fmus, tmp_path / "pr", "--step", 1e-5)
    for q in cosim.QUANTITIES:
        assert abs(lc[q] / reference[q] - 1) < TARGET, (q, lc[q], reference[q])
        assert abs(lc[q] / reference[q] - 1) < 1e-5  # what it is now: a regression guard
        assert lc[q] == pytest.approx(pr[q], rel=1e-10), q
    # the absorber's own running maximum equals the project master's refined peak
    assert pr["contact_force_max"] == pytest.approx(pr["peak_contact_force"], rel=1e-9)
    # ... and sampling at the communication points alone would miss it by ~2 %
    assert lc["contact_force_sampled_max"] < (1 - 1e-2) * lc["peak_contact_force"]
    assert lc["diverged_at"] is None and lc["energy_error"] < 1e-6


def test_substeps_with_unchanged_drive_inputs_keep_extrapolating(fmus, tmp_path):
    """The project's master samples the contact force by sub-stepping the absorber inside a
    communication step with the drive inputs unchanged: the absorber keeps extrapolating, so
    the coupled result is that of one step per H (had it reset the drive at every sub-step,
    the KE error at H = 1e-4 would be of order 1e-1, not 3e-4)."""
    sub = _cli(fmus, tmp_path / "a", "--step", 1e-4)       # 10 sub-steps of 1e-5 per step
    assert sub["steps"] == math.ceil(cosim.Scenario().t_stop / 1e-4 - 1e-9)
    one = _cli(fmus, tmp_path / "b", "--step", 1e-4, "--master", "libcosim")  # one per step
    assert sub["ke_mid_max"] == pytest.approx(one["ke_mid_max"], rel=1e-8)
    assert sub["peak_contact_force"] == pytest.approx(one["peak_contact_force"], rel=1e-8)


def test_kinematic_discarded_steps_roll_back_exactly(fmus, tmp_path):
    """As for the force port (tests/harness/cosim/test_cosim.py): every 2e-4 s step is discarded by the
    carriage and redone as two halves, which reproduces the run at 1e-4 s; the saved states
    carry the drive (its states and the inputs last applied) and the running peak."""
    plain = _cli(fmus, tmp_path / "a", "--step", 1e-4)
    rolled = _cli(fmus, tmp_path / "b", "--step", 2e-4, "--carriage-max-step", 1e-4)
    assert plain["rollbacks"] == 0 and rolled["discards"] == rolled["rollbacks"] > 0
    for q in ("peak_contact_force", "ke_mid_max", "contact_force_max"):
        assert rolled[q] == pytest.approx(plain[q], rel=1e-12), q


_STATE_SCRIPT = r"""
import json, sys
from fmpy.fmi1 import FMICallException
from harness.hosts.fmpy_host import shared_host
a = shared_host(sys.argv[1], "absorber")
a.start(0.0, 0.01, tolerance=1e-12, reals={"M": 0.05, "V": 5.0, "F_ext": -0.49, "y_drive": 0.0,
        "v_drive": -5.0, "a_drive": -9.81, "k_drive": 2e4, "c_drive": 4.0})
out = {"initial": a.get("F_drive", "dF_drive")}
try:
    a.fmu.setReal([a.vr["v_drive"]], [float("nan")])
except FMICallException as e:
    out["refused"] = [int(e.status), a.messages[-1][1]]
a.set(v_drive=-5.0)
s0 = a.get_state()
names = ("y_impactor", "F_drive", "dF_drive", "contact_force_max", "KE_mid_max")
def run():
    for k in range(40):
        a.set(y_drive=-5.0 * k * 1e-4 - 1e-6 * k, v_drive=-5.0 + 0.1 * k, a_drive=-9.81)
        a.do_step(k * 1e-4, 1e-4)
    return a.get(*names)
out["first"] = run()
blob = a.fmu.serializeFMUstate(a.get_state())
a.set_state(s0)
out["replay"] = run()
a.set_state(a.fmu.deSerializeFMUstate(blob))
out["restored"] = a.get(*names)
print(json.dumps(out))
"""


def test_kinematic_absorber_refuses_bad_input_and_restores_its_state(fmus):
    """F_drive, dF_drive at t = 0 from the start values (dF = c (a_d - a_s), a_s = F_ext / M);
    a non-finite drive input is fmi2Error naming it; a replay from a saved state (drive
    states, the inputs last applied, the running peak) and a deserialised state give the same
    bits."""
    proc = subprocess.run([sys.executable, "-c", _STATE_SCRIPT, str(fmus[0])], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["initial"][0] == 0.0
    assert out["initial"][1] == pytest.approx(4.0 * (-9.81 + 0.49 / 0.05), rel=1e-12)
    assert out["refused"][0] == Fmi2Status.Error
    assert "input v_drive [m/s] = nan is invalid" in out["refused"][1]
    assert out["first"] == out["replay"] == out["restored"]
    assert out["first"][1] != 0.0 and out["first"][3] > 0.0


def test_cosim_command_takes_port_and_master(fmus, tmp_path):
    from harness.cli import build_parser
    args = build_parser().parse_args(["cosim", "--port", "kinematic", "--master", "libcosim"])
    assert (args.port, args.master) == ("kinematic", "libcosim")
    absorber, carriage = fmus  # Gauss-Seidel has no meaning for the kinematic port: refused
    proc = subprocess.run([sys.executable, "-m", "harness", "cosim", "--port", "kinematic",
                           "--method", "gauss-seidel", "--absorber-fmu", str(absorber),
                           "--carriage-fmu", str(carriage), "--out", str(tmp_path),
                           "--no-reference"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode != 0 and "use jacobi" in proc.stderr, proc.stderr[-2000:]


@pytest.mark.slow
def test_kinematic_port_is_second_order_in_libcosim_and_the_force_port_first(tmp_path):
    """Convergence over four steps (1e-4 ... 1e-5 s) in libcosim: the kinematic port's error
    falls as H^2 or faster (measured: KE_mid_max orders 4.3, 3.0, 2.4 between successive
    steps; peak force slope 2.6, its error changing sign between 5e-5 and 2e-5), the force
    port's as H (orders ~1)."""
    cmd = [sys.executable, "-m", "harness", "cosim", "--sweep-ports", "--steps",
           "1e-4,5e-5,2e-5,1e-5", "--out", str(tmp_path)]
    subprocess.run(cmd, cwd=ROOT, check=True, timeout=1200, capture_output=True)
    study = json.loads((tmp_path / "cosim_ports_error_vs_step.json").read_text())
    kin, force = study["orders"]["kinematic/libcosim"], study["orders"]["force/libcosim"]
    assert len(kin["ke_mid_max"]["pairs"]) == 3
    assert min(o["order"] for o in kin["ke_mid_max"]["pairs"]) >= 2.0, kin
    for q in cosim.QUANTITIES:
        assert kin[q]["slope"] >= 2.0, (q, kin[q])
        assert 0.7 < force[q]["slope"] < 1.5, (q, force[q])
    assert (tmp_path / "cosim_ports_error_vs_step.png").exists()
