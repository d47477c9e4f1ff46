"""Helpers of the importer tests (tests/harness/hosts/, tests/harness/fmu/): fmpy running the
same FMU as the importer under test, and the FMU's default experiment. Imported by name
(pyproject.toml puts tests/ on the path)."""
import numpy as np
from fmpy import read_model_description, simulate_fmu

#: the variable that names the Python an FMU starts in a host without one
OVERRIDE = "BISTABLE_ABSORBER_PYTHON"


def default_experiment(fmu):
    de = read_model_description(str(fmu)).defaultExperiment
    return float(de.startTime or 0.0), float(de.stopTime), float(de.stepSize), float(de.tolerance)


def fmpy_outputs(fmu, names, stop, step, tolerance=None, start_values=None):
    res = simulate_fmu(str(fmu), stop_time=stop, output_interval=step, output=list(names),
                       relative_tolerance=tolerance, start_values=start_values or {})
    return {name: np.asarray(res[name]) for name in ["time", *names]}
