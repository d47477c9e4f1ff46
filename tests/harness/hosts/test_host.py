"""harness/hosts/fmpy_host.py: named statuses, one error type with function, status and log, and
the extraction folders removed on close and at process exit (fmpy's extract leaves them behind).

The FMUs run in a child process: its exit (and what it leaves in the temporary folder) is
part of what is checked."""
import json
import subprocess
import sys
from pathlib import Path

from harness.hosts.fmpy_host import FMUError, FMUInputError, FMUIntegrationError, Fmi2Status

ROOT = Path(__file__).resolve().parents[3]

SCRIPT = r'''
import json, os, sys
from harness.hosts.fmpy_host import FMUError, FMUInputError, Fmi2Status, HostedFMU

path = sys.argv[1]
closed = HostedFMU(path, "host-closed")
closed_dir = closed.unzipdir
assert os.path.isdir(closed_dir)
closed.close()
assert not os.path.exists(closed_dir)

h = HostedFMU(path, "host-open")      # left open: its folder goes at exit
out = {"open_dir": h.unzipdir, "closed_dir": closed_dir}
try:
    h.start(0.0, 0.01, reals={"M": 0.05, "V": -1.0})
except FMUInputError as exc:
    out["input_error"] = [exc.function, int(exc.status), exc.status.name, exc.log, str(exc)]
h.reset()
h.start(0.0, 0.01, reals={"M": 0.05, "V": 2.0})
out["steps"] = [h.do_step(0.0, 5e-3).name]
h.reset()  # a contact so stiff that the integrator cannot complete a step: fmi2Discard
h.start(0.0, 0.01, reals={"M": 0.05, "V": 2.0, "K_c": 1e300})
out["steps"].append(h.do_step(0.0, 5e-3).name)
out["message_status"] = sorted({type(s).__name__ for s, _ in h.messages})
print(json.dumps(out), flush=True)
'''


def test_statuses_errors_and_extraction_folders(small_fmu, tmp_path):
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(small_fmu)], capture_output=True,
                          text=True, timeout=300, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    function, status, name, log, text = out["input_error"]
    assert (function, status, name) == ("fmi2SetReal", 3, "Error")
    assert "impact velocity" in log and "\n" not in log and "PyObject_CallMethod" not in log
    assert text.startswith("the FMU BistableAbsorber.fmu refused a value (fmi2SetReal): ")
    assert out["steps"] == ["OK", "Discard"]
    assert out["message_status"] == ["Fmi2Status"]
    assert not Path(out["closed_dir"]).exists()
    assert not Path(out["open_dir"]).exists()   # removed at exit


def test_error_types():
    assert [s.value for s in Fmi2Status] == [0, 1, 2, 3, 4, 5]
    assert [s.name for s in Fmi2Status] == ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
    assert issubclass(FMUInputError, ValueError) and issubclass(FMUIntegrationError, FMUError)
    err = FMUError("x", "fmi2DoStep", 4, "log")
    assert err.status is Fmi2Status.Fatal and err.function == "fmi2DoStep" and err.log == "log"
    assert FMUError("x", "f", 17).status == 17      # an illegal code stays what it was
