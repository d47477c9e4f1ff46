"""What the tests need to run one check against the FMI 2.0 and the FMI 3.0 build alike.

The FMU tests reach the FMU through harness.hosts.fmu_backend.AbsorberFMU, which speaks FMI
2.0's calls to both versions (an FMI 3.0 FMU through harness/hosts/fmi3_as_fmi2.py); what
differs is written here once:

* ``VERSIONS`` and ``fmu_path(request, name, version)``: the session fixture of a build
  (``small_fmu``, ``sweep_fmu``, ``default_fmu``) for that FMI version (conftest.py: the
  ``*_fmu3`` fixtures); ``hosted(request, name, instance_name)``: that build hosted for a
  fixture parametrised by VERSIONS, closed when the fixture ends;
* ``words(text, version)``: a message the tests look for, in that version's words (the
  functions, lifecycle states and variable types of FMI 3.0: fmi3DoStep, 'stepMode',
  Float64, ...), written here independently of the FMU's own translation;
* ``output_names(names, version)``: per-layer outputs name[1]..name[N] (FMI 2.0) as the
  arrays ``name`` (FMI 3.0), the values in the same order;
* ``TWO_THREADS``: the two-thread script that calls each version's C functions directly
  (test_fmu_instantiate.py, test_fmu3.py), after that version's prelude.
"""
import re

VERSIONS = (2, 3)
IDS = ("fmi2", "fmi3")

_FMI3_WORDS = (
    ("fmi2SetupExperiment", "fmi3EnterInitializationMode"), ("fmi2SetReal", "fmi3SetFloat64"),
    ("fmi2GetReal", "fmi3GetFloat64"), ("fmi2SetInteger", "fmi3SetInt32"),
    ("fmi2SetFMUstate", "fmi3SetFMUState"), ("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"),
    ("fmi2GetFMUstate", "fmi3GetFMUState"), ("fmi2ExitInitializationMode", "fmi3ExitInitializationMode"),
    ("fmi2EnterInitializationMode", "fmi3EnterInitializationMode"), ("fmi2DoStep", "fmi3DoStep"),
    ("fmi2Terminate", "fmi3Terminate"), ("'stepComplete'", "'stepMode'"),
    ("'stepFailed'", "'stepDiscarded'"), ("not Integer", "not Int32"), ("not Real", "not Float64"),
)


def fmu_path(request, name, version):
    """The session fixture ``name`` (e.g. "small_fmu") built for FMI ``version``."""
    return request.getfixturevalue(name if version == 2 else f"{name}3")


def hosted(request, name, instance_name):
    """An AbsorberFMU on the session build ``name`` for the fixture's version
    (``request.param``), closed at the fixture's end."""
    from harness.hosts.fmu_backend import AbsorberFMU
    f = AbsorberFMU(fmu_path(request, name, request.param), instance_name=instance_name)
    request.addfinalizer(f.close)
    return f


def words(text, version):
    """``text`` (FMI 2.0's words) as the FMU of ``version`` says it."""
    if version == 2:
        return text
    for old, new in _FMI3_WORDS:
        text = text.replace(old, new)
    return text


def output_names(names, version):
    """``names`` for ``version``: FMI 3.0 reads name[1]..name[N] as one array ``name`` (they
    must come whole and in order)."""
    if version == 2:
        return list(names)
    out = []
    for name in names:
        m = re.fullmatch(r"(\w+)\[(\d+)\]", name)
        if not m:
            out.append(name)
        elif m.group(2) == "1":
            out.append(m.group(1))
    return out


def version_of(host):
    """The FMI version of an AbsorberFMU (or any fmpy_host.HostedFMU)."""
    return getattr(host.fmu, "fmi_version", 2)


#: Refusals and steps from two threads at once, then 80 instantiations from 80 threads; prints
#: {"fatal", "refused", "steps", "instantiated"} as JSON. Its prelude (one per FMI version) loads
#: the FMU as ``fmu`` and defines instantiate(name), initialise(c), set_eta(c, value) (raising
#: fmpy's FMICallException where refused), do_step(c, t, h) and free_instance(c).
TWO_THREADS = r'''
import json, threading
from fmpy.fmi1 import FMICallException
out = {"fatal": 0, "refused": 0, "steps": 0}
a, b = instantiate(b"refuser"), instantiate(b"stepper")
for c in (a, b):
    initialise(c)
def refuse():
    for _ in range(1000):  # eta = -1 after initialisation: an error, never fatal (4)
        try:
            set_eta(a, -1.0)
        except FMICallException as exc:
            out["fatal" if exc.status == 4 else "refused"] += 1
def step():
    t = 0.0
    for _ in range(1000):
        do_step(b, t, 1e-5)
        t += 1e-5
        out["steps"] += 1
threads = [threading.Thread(target=refuse), threading.Thread(target=step)]
[t.start() for t in threads]
[t.join() for t in threads]
made = [None] * 80
def make(k):
    made[k] = instantiate(b"concurrent%d" % k)
threads = [threading.Thread(target=make, args=(k,)) for k in range(80)]
[t.start() for t in threads]
[t.join() for t in threads]
out["instantiated"] = sum(c is not None for c in made)
for c in made + [a, b]:
    if c is not None:
        free_instance(c)
print(json.dumps(out))
'''
