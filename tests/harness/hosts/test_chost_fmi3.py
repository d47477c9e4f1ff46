"""The FMI 3.0 build in a C host without Python (harness/hosts/c_host/fmi3_host.c) under
``env -i PATH=/usr/bin:/bin``: the FMU starts its own Python and reproduces the FMI 2.0
build's numbers bit for bit (issue 23's acceptance: an importer independent of fmpy)."""
import shutil

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from bistable_absorber import UNDAMPED
from harness.hosts.chost3 import run_fmi3_host
from harness.hosts.fmu_backend import AbsorberFMU

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")

OUTPUTS = ["KE_mid_max", "y_impactor", "contact_force", "energy_error"]


def test_fmi3_build_in_a_c_host_matches_the_fmi2_build_through_fmpy(small_fmu, small_fmu3):
    p = UNDAMPED.with_(n_layers=10)
    stop, step = p.T_s_s, p.T_s_s / 20
    start = {"M": p.M0_kg, "V": p.V0_m_per_s}
    runs = run_fmi3_host(small_fmu3, start, OUTPUTS + ["KE", "strain"], stop, step,
                         tolerance=1e-10, reset=True, state=True)
    main = runs["main"]
    assert main["time"][-1] == pytest.approx(stop) and main["KE"].shape == (21, 10)
    fmu2 = AbsorberFMU(small_fmu, instance_name="chost3-compare")
    try:
        ref = fmu2.run(p.M0_kg, p.V0_m_per_s, rtol=1e-10, stop_time=stop, step_size=step,
                       outputs=tuple(OUTPUTS + [f"KE[{i}]" for i in range(1, 11)]))
    finally:
        fmu2.close()
    for name in OUTPUTS:
        assert main[name][-1] == ref[name], name
    assert list(main["KE"][-1]) == [ref[f"KE[{i}]"] for i in range(1, 11)]
    # fmi3Reset and the saved and deserialized states reproduce the run in the C host
    for run in ("reset", "restored", "deserialized"):
        np.testing.assert_array_equal(runs[run]["KE_mid_max"][-1], main["KE_mid_max"][-1])
        np.testing.assert_array_equal(runs[run]["KE"][-1], main["KE"][-1])


def test_default_fmi3_build_in_a_c_host_reproduces_the_fmi2_ke_mid_max(default_fmu, default_fmu3):
    de = read_model_description(str(default_fmu)).defaultExperiment
    stop, step = float(de.stopTime), float(de.stepSize)
    fmpy2 = simulate_fmu(str(default_fmu), output=["KE_mid_max"])["KE_mid_max"]
    runs = run_fmi3_host(default_fmu3, {}, ["KE_mid_max"], stop, step,
                         tolerance=float(de.tolerance))
    assert runs["main"]["KE_mid_max"][-1] == fmpy2[-1]  # 1,000 steps, bit for bit
    assert fmpy2[-1] == pytest.approx(3.863e-3, rel=1e-3)


def test_the_python_it_starts_can_be_chosen_and_a_missing_one_fails_cleanly(small_fmu3, tmp_path):
    import sys
    from harness.hosts.chost import CHostError
    p = UNDAMPED.with_(n_layers=10)
    args = (small_fmu3, {"M": p.M0_kg, "V": p.V0_m_per_s}, ["KE_mid_max"], p.T_s_s / 10,
            p.T_s_s / 20)
    ok = run_fmi3_host(*args, environment={"BISTABLE_ABSORBER_PYTHON": sys.executable})
    assert ok["main"]["KE_mid_max"][-1] == run_fmi3_host(*args)["main"]["KE_mid_max"][-1]
    missing = str(tmp_path / "nowhere" / "python")
    with pytest.raises(CHostError) as err:
        run_fmi3_host(*args, environment={"BISTABLE_ABSORBER_PYTHON": missing})
    text = str(err.value)
    assert "exit status 1" in text and "[status 3]" in text  # NULL and fmi3Error, no crash
    assert missing in text and "BISTABLE_ABSORBER_PYTHON" in text
