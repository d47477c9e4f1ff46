"""A stateful FMI fuzzer: random call sequences against the oracle of fuzz_oracle.py.

Hypothesis's RuleBasedStateMachine draws sequences of FMI 2.0 calls on two instances of the
N = 10 FMU (instantiate with and without loggingOn, free, setupExperiment, enter/exit
initialisation, setReal of valid and invalid values and of references that cannot be set,
getReal, doStep at the right and wrong times and sizes, get/set/free/serialise/deserialise FMU
state on four shared slots, a corrupt serialised state, reset, terminate) and checks each reply:
the status the standard asks for, a logged message with every fmi2Error and fmi2Warning
whether or not loggingOn is set, variables that read back as the oracle says (a refused call
changes nothing), outputs that a restored state gives back bit for bit, never fmi2Fatal.
The calls run in a worker process (fuzz_host.py): a crash or a call over 10 s fails the
sequence, and Hypothesis shrinks it to a minimal one.  Through fmpy (fuzz_worker.py) and
through a C host with no Python in it (fuzz_worker.c, bare environment).

Seeded (derandomised): the same sequences every run.  The default run draws 360 sequences
(the N = 10 build through fmpy and the C host; the kinematic-port build through fmpy);
``-m slow`` 10,000 (7,000 fmpy, 3,000 C host).
"""
from __future__ import annotations

import pytest
from fmpy import extract, read_model_description
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import initialize, precondition, rule, run_state_machine_as_test

from fuzz_host import Worker, compile_c_worker
from fuzz_oracle import DEFAULTS, ERROR, FATAL, OK, WARNING, Model
from fuzz_state_rules import INSTANCES, FMUStateRules

#: what each fuzzed variable is set to: valid values, values only valid together, invalid ones
VALUES = {
    "eta": [0.0, 0.164, -1.0, float("nan")],
    "M": [0.05, 0.18778984820510486, 1e-6, 1e3, 0.0, -1.0, 2e3, float("nan"), float("inf")],
    "V": [2.0, 3.5900708828760446, 0.0, 1e3, -1.0, 1e300, float("nan"), float("-inf")],
    "b2": [11870000.0, 11871187.0, 5e-324, float("nan")],
    "b3": [1524000000.0, 1.02 * 1524000000.0, 1.03 * 1524000000.0, 2 * 1524000000.0, -1.0],
    "tolerance": [1e-12, 1e-9, 0.5, 0.0, 1e-20, 1.0, float("nan")],
    # the kinematic port's, where the build has it
    "k_drive": [2.0e4, 0.0, 5.0e3, -1.0, float("nan")],
    "c_drive": [4.0, 0.0, -2.0, float("inf")],
    "F_ext": [0.0, -0.49, 5.0, float("nan"), float("-inf")],
    "y_drive": [0.0, 1e-3, -1e-3, float("nan")],
    "v_drive": [0.0, -3.59, 1.0, float("inf")],
    "a_drive": [0.0, -9.81, float("nan")],
}
#: variables that cannot be set (an output, a calculated parameter) and a reference nobody has
NOT_SETTABLE = ("KE_mid_max", "T_s", 99999)
#: outputs compared bit for bit after a state is restored (those the build has)
OUTPUTS = ("KE_mid_max", "t_KE_mid_max", "y_impactor", "v_impactor", "contact_force",
           "energy_error", "E_kinetic", "F_drive", "dF_drive")


class FMIFuzzer(FMUStateRules):
    """Two instances, four state slots, four buffers; ``worker``, ``vr``, ``T_s`` are set on
    the class by the test that runs it."""
    worker = vr = T_s = defaults = values = outputs = None

    def __init__(self):
        super().__init__()
        self.model = {}  # live instance -> Model
        self.logging = {}
        self.slots = {}  # slot -> (owner, Model, outputs) of a live state; absent: NULL
        self.buffers = {}  # buffer -> (Model, outputs), or None: corrupt
        self.worker.call("clear", 0)  # the slots of earlier sequences: their states are gone
        self.worker_start = self.worker.starts  # a worker that died since holds nothing of ours

    def live(self, i):
        """Instance ``i`` if it lives, else another that does (rules run on live ones)."""
        return i if i in self.model else min(self.model)

    # -- one call, checked ---------------------------------------------------------------------
    def call(self, expected, *words):
        reply = self.worker.call(*words)
        allowed = expected if isinstance(expected, set) else {expected}
        assert reply.status != FATAL, f"{words}: fmi2Fatal"
        assert reply.status in allowed, f"{words}: status {reply.status}, expected {allowed}"
        inst = words[1]
        if reply.status == ERROR and inst in self.model:
            assert ERROR in reply.logged, f"{words}: fmi2Error without a logged error"
        if reply.status == WARNING:
            assert WARNING in reply.logged, f"{words}: fmi2Warning without a logged warning"
        return reply

    def read(self, i, names):
        return self.call(OK, "getr", i, len(names), *(self.vr[n] for n in names)).values

    def check_values(self, i):
        names = list(self.model[i].values)
        got = [float(v) for v in self.read(i, names)]
        expect = [self.model[i].values[n] for n in names]
        assert got == expect, f"instance {i}: {dict(zip(names, got))} != {dict(zip(names, expect))}"

    # -- lifecycle -----------------------------------------------------------------------------
    @initialize(logging=st.booleans())
    def first_instance(self, logging):
        self.instantiate(0, logging)

    @precondition(lambda self: len(self.model) < len(INSTANCES))
    @rule(i=st.sampled_from(INSTANCES), logging=st.booleans())
    def instantiate(self, i, logging):
        if i in self.model:
            return
        self.call(OK, "new", i, int(logging))
        self.model[i], self.logging[i] = Model(self.defaults), logging
        self.check_values(i)

    @precondition(lambda self: len(self.model) < len(INSTANCES))
    @rule(call=st.sampled_from(["enter", "exit", "term", "reset", "step", "gets", "sets", "getr"]))
    def call_a_freed_instance(self, call):
        i = next(j for j in INSTANCES if j not in self.model)
        args = {"step": (0.0, 1e-3), "gets": (0,), "sets": (0,), "getr": (1, self.vr["M"])}
        self.call(ERROR, call, i, *args.get(call, ()))  # a NULL component: refused, no crash

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), on=st.booleans())
    def set_debug_logging(self, i, on):
        self.call(OK, "debug", self.live(i), int(on))

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), tol_defined=st.booleans(),
          tol=st.sampled_from([1e-10, 0.5, 0.0, 1e-20, float("nan")]),
          start=st.sampled_from([0.0, 1.5, float("nan")]), stop_defined=st.booleans(),
          stop=st.sampled_from([1.0, 1e-3, 3.0, 0.0, -1.0, 2e4, float("inf")]))
    def setup(self, i, tol_defined, tol, start, stop_defined, stop):
        i = self.live(i)
        stop = start + stop * self.T_s  # stop in T_s after the start
        m = self.model[i]
        self.call(m.expect_setup(tol_defined, tol, start, stop_defined, stop), "setup", i,
                  int(tol_defined), tol, start, int(stop_defined), stop)

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), which=st.sampled_from(["enter", "exit", "term", "reset"]))
    def lifecycle(self, i, which):
        i = self.live(i)
        m = self.model[i]
        expected = {"enter": m.expect_enter, "exit": lambda: m.expect_exit(self.T_s),
                    "term": m.expect_terminate, "reset": m.reset}[which]()
        self.call(expected, which, i)
        self.check_values(i)

    @precondition(lambda self: any(m.life == "instantiated" for m in self.model.values()))
    @rule(stop=st.sampled_from([None, 1.0, 3.0]), tol=st.sampled_from([None, 1e-10, 0.5]))
    def start_a_run(self, stop, tol):
        """A valid setup, enter and exit in a row: most sequences should get to run."""
        i = next(j for j, m in self.model.items() if m.life == "instantiated")
        self.setup(i, tol is not None, tol or 0.0, 0.0, stop is not None, stop or 0.0)
        self.lifecycle(i, "enter")
        self.lifecycle(i, "exit")

    # -- values --------------------------------------------------------------------------------
    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), data=st.data())
    def set_real(self, i, data):
        i = self.live(i)
        values = self.values  # the variables this build has
        names = data.draw(st.lists(st.sampled_from(list(values) + list(NOT_SETTABLE)),
                                   min_size=1, max_size=2))
        pairs = [(n, data.draw(st.sampled_from(values[n])) if n in values else 1.0) for n in names]
        m = self.model[i]
        expected = m.expect_set_real([(n if n in values else None, v) for n, v in pairs])
        refs = [self.vr.get(n, n) for n, _ in pairs]
        self.call(expected, "setr", i, len(pairs), *refs, *(v for _, v in pairs))
        self.check_values(i)  # a refused vector changed nothing, an accepted one all of it

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES))
    def get_unknown_reference(self, i):
        self.call(ERROR, "getr", self.live(i), 2, self.vr["M"], 99999)

    # -- stepping ------------------------------------------------------------------------------
    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES),
          when=st.sampled_from(["now", "now", "now", "gap", "back", "nan"]),
          h=st.sampled_from([1e-3, 0.13, 1.0, 3.0, 0.0, -1.0, float("nan"), float("inf"), 1e300]))
    def do_step(self, i, when, h):
        i = self.live(i)
        m = self.model[i]
        h = h * self.T_s
        t = {"now": m.time, "gap": m.time + 1e-4, "back": m.time - 1e-4, "nan": float("nan")}[when]
        reply = self.call(m.expect_step(t, h, self.T_s), "step", i, t, h)
        m.after_step(reply.status, t, h)

    @precondition(lambda self: any(m.life == "stepComplete" for m in self.model.values()))
    @rule(h=st.sampled_from([1e-3, 0.13, 1.0]))
    def step_on(self, h):
        """A valid step of a running instance: most sequences should step far."""
        i = next(j for j, m in self.model.items() if m.life == "stepComplete")
        self.do_step(i, "now", h)

    # -- FMU state (fuzz_state_rules.FMUStateRules) ---------------------------------------
    def saved_outputs(self, i):
        return dict(zip(self.outputs, self.read(i, self.outputs)))

    def teardown(self):
        if self.worker.starts == self.worker_start:
            for i in list(self.model):
                self.worker.call("free", i)


def _run(worker_kind, fmu_path, tmp_path, examples):
    md = read_model_description(str(fmu_path))
    unzipdir = extract(str(fmu_path), unzipdir=str(tmp_path / "fmu"))
    kind = "python" if worker_kind == "python" else compile_c_worker(tmp_path)
    worker = Worker(kind, unzipdir, md.coSimulation.modelIdentifier, md.guid)
    FMIFuzzer.worker = worker
    FMIFuzzer.vr = {v.name: v.valueReference for v in md.modelVariables}
    worker.call("new", 0, 0)  # T_s, a calculated parameter, has no start value to read
    T_s, M0 = worker.call("getr", 0, 2, FMIFuzzer.vr["T_s"], FMIFuzzer.vr["M"]).values
    FMIFuzzer.T_s = float(T_s)
    FMIFuzzer.defaults = {k: v for k, v in dict(DEFAULTS, M=float(M0)).items()
                          if k in FMIFuzzer.vr}
    FMIFuzzer.values = {k: v for k, v in VALUES.items() if k in FMIFuzzer.vr}
    FMIFuzzer.outputs = [k for k in OUTPUTS if k in FMIFuzzer.vr]
    worker.call("free", 0)
    try:
        run_state_machine_as_test(FMIFuzzer, settings=settings(
            max_examples=examples, stateful_step_count=60, deadline=None, derandomize=True,
            database=None, suppress_health_check=list(HealthCheck)))
    finally:
        worker.close()


@pytest.fixture(scope="module")
def drive_fmu(tmp_path_factory):
    """N = 10 with the kinematic port (F_ext, the drive's inputs and parameters)."""
    from harness.fmu import build as fmubuild
    return fmubuild.build(tmp_path_factory.mktemp("fuzz_drive") / "BistableAbsorber.fmu",
                          n_layers=10, outputs=(), drive_input=True, warm=False,
                          reference=False)


@pytest.mark.parametrize("worker_kind, examples", [("python", 160), ("c", 80)])
def test_fuzzed_call_sequences_get_the_statuses_the_standard_asks_for(
        small_fmu, tmp_path, worker_kind, examples):
    _run(worker_kind, small_fmu, tmp_path, examples)


def test_fuzzed_call_sequences_on_the_kinematic_port(drive_fmu, tmp_path):
    # the build a coupled system uses: inputs set every step, at any time
    _run("python", drive_fmu, tmp_path, 120)


@pytest.mark.slow
@pytest.mark.parametrize("worker_kind, examples", [("python", 7000), ("c", 3000)])
def test_ten_thousand_fuzzed_call_sequences(small_fmu, tmp_path, worker_kind, examples):
    _run(worker_kind, small_fmu, tmp_path, examples)
