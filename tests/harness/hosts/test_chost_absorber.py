"""The absorber FMU in a plain C host (harness/hosts/c_host/fmi2_host.c), not only inside
Python."""
import shutil

import numpy as np
import pytest

from bistable_absorber import UNDAMPED
from harness.hosts.chost import run_c_host
from harness.hosts.fmu_backend import AbsorberFMU

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")

OUTPUTS = ["KE_mid_max", "KE_mid", "y_impactor", "contact_force", "energy_error"]


def test_absorber_runs_in_a_c_host_and_matches_fmpy(small_fmu):
    p = UNDAMPED.with_(n_layers=10)
    stop, step = p.T_s_s, p.T_s_s / 20
    start = {"M": p.M0_kg, "V": p.V0_m_per_s}
    res = run_c_host(small_fmu, start_values=start, outputs=OUTPUTS, stop_time=stop,
                     step_size=step, tolerance=1e-10, reset=True, state=True, timeout=300)
    main = res.main
    assert main["time"][-1] == pytest.approx(stop)
    assert main["energy_error"][-1] < 1e-8
    # identical to the same FMU driven by fmpy in this process
    fmu = AbsorberFMU(small_fmu, instance_name="chost-compare")
    ref = fmu.run(p.M0_kg, p.V0_m_per_s, rtol=1e-10, stop_time=stop, step_size=step,
                  outputs=tuple(OUTPUTS))
    for name in OUTPUTS:
        assert main[name][-1] == ref[name], name
    # fmi2Reset in the C host reproduces the run; so do the saved and the deserialized state
    for run in ("reset", "restored", "deserialized"):
        other = res.runs[run]
        np.testing.assert_array_equal(other["KE_mid_max"][-1], main["KE_mid_max"][-1])
        np.testing.assert_array_equal(other["y_impactor"][-1], main["y_impactor"][-1])


def test_c_host_that_never_calls_finalize_exits_cleanly(small_fmu):
    # A generic host (fmusim, OMSimulator) does not call pythonfmu's finalizePythonInterpreter
    # before exiting.  Without the FMU's own exit handler (fmu_library.guard_c_host_exit)
    # 20 of 20 such processes aborted at exit (status 134) after a correct simulation.
    p = UNDAMPED.with_(n_layers=10)
    for _ in range(3):
        res = run_c_host(small_fmu, start_values={"M": p.M0_kg, "V": p.V0_m_per_s},
                         outputs=["KE_mid_max"], stop_time=p.T_s_s / 10, step_size=p.T_s_s / 20,
                         finalize=False, debug_logging=False, timeout=300)  # raises on exit status != 0
        assert res.main["KE_mid_max"][-1] > 0
