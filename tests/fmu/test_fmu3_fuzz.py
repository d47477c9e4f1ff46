"""A stateful fuzzer for the FMI 3.0 build: random call sequences against fuzz3_oracle.py.

test_fmu_fuzz.py's machine for FMI 3.0, in a worker process (a crash or a call over 10 s fails
the sequence): through fmpy's FMU3Slave (fuzz3_worker.py) and through a C host with no Python
in it (fuzz3_worker.c, bare environment: the FMU starts its own Python); two instances of the N = 10
build with every per-layer output as arrays (``small_fmu3``) and of the kinematic-port build
(``small_drive_fmu3``); instantiate with loggingOn on and off (and eventModeUsed = true,
refused), free, fmi3SetDebugLogging with and without categories, enter/exit initialisation
(with the experiment's tolerance, start and stop), enter/exit configuration mode, fmi3SetUInt64
of the structural parameter N, fmi3SetFloat64/GetFloat64 of valid and invalid values, of
arrays, of ``time`` and of references that cannot be set, with right and wrong nValues,
fmi3DoStep at the right and wrong times and sizes, get/set/free/serialize/deserialize FMU state
on four shared slots, a corrupt serialized state, reset, terminate.  Each reply is checked:
the status the oracle asks for, never fmi3Fatal, a logged error for every fmi3Error, a logged
warning for every fmi3Warning where warnings are enabled, no message below fmi3Error in a
category that is not enabled, variables that read back as the oracle says (a refused call
changes nothing), outputs that a restored state gives back bit for bit, outputs a Discard
leaves as they were, finite outputs after a completed step, and a getter that writes no more
than nValues values.

Seeded (derandomised): the same sequences every run.  The default run draws 660 sequences
(through fmpy 300 on the N = 10 build and 200 on the kinematic port, through C 100 and 60);
``-m slow`` 5,400 (fmpy 2,400 and 1,200, C 1,200 and 600).
"""
from __future__ import annotations

import pytest
from fmpy import extract, read_model_description
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import initialize, precondition, rule, run_state_machine_as_test

from fuzz3_oracle import (CATEGORIES, CONFIG, DISCARD, ERROR, FATAL, INIT, INSTANTIATED, OK,
                          STEP_COMPLETE, WARNING, Model3, allowed_message, finite,
                          warning_required)
from fuzz_host import HERE, Worker, compile_c_worker
from fuzz_oracle import DEFAULTS
from fuzz_state_rules import INSTANCES, FMUStateRules
from test_fmu_fuzz import VALUES

#: Float64 references that cannot be set: outputs, a calculated parameter, the independent
#: variable, an array output, N (a UInt64) and a reference nobody has
NOT_SETTABLE = ("KE_mid_max", "T_s", "time", "KE", "N", 99999)
#: scalar outputs compared bit for bit (those the build has), then the arrays
OUTPUTS = ("KE_mid_max", "t_KE_mid_max", "y_impactor", "v_impactor", "contact_force",
           "contact_force_max", "energy_error", "E_kinetic", "F_drive", "dF_drive")
ARRAYS = ("KE", "strain", "KE_max")
#: values tried for N (this build's is 10)
N_VALUES = (10, 10, 5, 0, 11, 2**63)
#: the warm-up of a new worker (fuzz_host.WARM_UP in FMI 3.0's words)
WARM_UP3 = (("new", 3, 0, 0), ("enter", 3, 0, 0.0, 0.0, 0, 0.0), ("exit", 3),
            ("step", 3, 0.0, 1e-6), ("gets", 3, 3), ("ser", 3, 3, 3), ("deser", 3, 3, 3),
            ("sets", 3, 3), ("frees", 3, 3), ("free", 3), ("clear", 0))


class Worker3(Worker):
    """fuzz_host.Worker for fuzz3_worker.py (or a compiled C worker, bare environment)."""
    warm_up = WARM_UP3

    def __init__(self, kind, unzipdir, model_identifier, token):
        super().__init__(kind, unzipdir, model_identifier, token)
        if kind == "python":
            self.cmd[1] = str(HERE / "fuzz3_worker.py")


class FMI3Fuzzer(FMUStateRules):
    """Two instances, four state slots, four buffers; ``worker``, ``vr``, ``T_s``,
    ``defaults``, ``values``, ``outputs``, ``n`` are set on the class by the test."""
    worker = vr = T_s = defaults = values = outputs = n = None

    def __init__(self):
        super().__init__()
        self.model = {}  # live instance -> Model3
        self.enabled = {}  # live instance -> the log categories enabled
        self.enabled_at_start = {}  # live instance -> those loggingOn enabled
        self.slots = {}  # slot -> (owner, Model3, outputs) of a live state; absent: NULL
        self.buffers = {}  # buffer -> (Model3, outputs), or None: corrupt
        self.worker.call("clear", 0)
        self.worker_start = self.worker.starts

    def live(self, i):
        return i if i in self.model else min(self.model)

    # -- one call, checked ---------------------------------------------------------------------
    def call(self, expected, *words):
        reply = self.worker.call(*words)
        allowed = expected if isinstance(expected, set) else {expected}
        logged = [(x // 10, x % 10) for x in reply.logged]
        assert reply.status != FATAL, f"{words}: fmi3Fatal"
        assert FATAL not in [s for s, _ in logged], f"{words}: a fatal message {logged}"
        assert reply.status in allowed, f"{words}: status {reply.status}, expected {allowed}"
        inst = words[1]
        if inst in self.model:
            enabled = self.enabled[inst]
            if reply.status == ERROR:
                assert ERROR in [s for s, _ in logged], f"{words}: fmi3Error without a logged error"
            if reply.status == WARNING and warning_required(enabled):
                assert WARNING in [s for s, _ in logged], \
                    f"{words}: fmi3Warning without a logged warning"
            bad = [(s, CATEGORIES[c] if c < len(CATEGORIES) else None) for s, c in logged
                   if not allowed_message(s, c, enabled)]
            assert not bad, f"{words}: messages {bad} logged with only {sorted(enabled)} enabled"
        assert "overrun" not in reply.values, f"{words}: wrote past nValues"
        return reply

    def check(self, what, ok, message):
        """An assertion with a name (what), so that a run exploring past a known finding can
        tell them apart; the test asserts every one."""
        assert ok, message

    def refs(self, names):
        """Value references and the number of values they hold (an array counts N)."""
        vrs = [self.vr.get(n, n) for n in names]
        return vrs, sum(self.n if n in ARRAYS else 1 for n in names)

    def getf(self, i, names, expected=OK):
        vrs, nv = self.refs(names)
        return self.call(expected, "getf", i, len(vrs), *vrs, nv).values

    def snapshot(self, i):
        """Every output, ``solver_steps`` and ``time`` by name, as text (bit for bit)."""
        out = self.getf(i, self.outputs + list(ARRAYS))
        names = self.outputs + [f"{a}[{k}]" for a in ARRAYS for k in range(1, self.n + 1)]
        snap = dict(zip(names, out))
        snap["solver_steps"], = self.call(OK, "geti", i, 1, self.vr["solver_steps"], 1).values
        snap["time"], = self.getf(i, ["time"])
        return snap

    def check_values(self, i):
        m = self.model[i]
        if m.life == CONFIG:
            return  # getters are not among Configuration Mode's calls: checked on leaving it
        names = list(m.values)
        # time: the current communication point, from fmi3ExitInitializationMode on (FMI 3.0
        # sets t := t_start there; what it reads in Initialization Mode is not said)
        with_time = m.life not in (INSTANTIATED, INIT)
        got = [float(v) for v in self.getf(i, names + (["time"] if with_time else []))]
        expect = [m.values[n] for n in names] + ([m.time] if with_time else [])
        assert got == expect, (f"instance {i} ({m.life}): "
                               f"{dict(zip(names + ['time'], got))} != "
                               f"{dict(zip(names + ['time'], expect))}")
        n = self.call(OK, "getu", i, 1, self.vr["N"], 1).values
        assert n == [str(self.n)], f"instance {i}: N reads {n}"

    # -- lifecycle -----------------------------------------------------------------------------
    @initialize(logging=st.booleans())
    def first_instance(self, logging):
        self.instantiate(0, logging, False)

    @precondition(lambda self: len(self.model) < len(INSTANCES))
    @rule(i=st.sampled_from(INSTANCES), logging=st.booleans(),
          event_mode=st.sampled_from([False, False, False, True]))
    def instantiate(self, i, logging, event_mode):
        if i in self.model:
            return
        if event_mode:  # no event mode: eventModeUsed = true must be refused, with a message
            reply = self.call(ERROR, "new", i, int(logging), 1)
            assert ERROR in [x // 10 for x in reply.logged], "a refused instantiation unlogged"
            return
        reply = self.call(OK, "new", i, int(logging), 0)
        self.model[i] = Model3(self.defaults)
        self.enabled[i] = set(CATEGORIES) if logging else set()
        self.enabled_at_start[i] = set(self.enabled[i])  # what fmi3Reset goes back to
        bad = [x for x in reply.logged if not allowed_message(x // 10, x % 10, self.enabled[i])]
        assert not bad, f"fmi3Instantiate(loggingOn = {logging}) logged {bad}"
        self.check_values(i)

    def forget_instance(self, i):  # (the free rule: FMUStateRules)
        super().forget_instance(i)
        del self.enabled[i]

    @precondition(lambda self: len(self.model) < len(INSTANCES))
    @rule(call=st.sampled_from(["exit", "term", "reset", "cfg", "xcfg", "step", "gets", "sets",
                                "getf", "enter"]))
    def call_a_freed_instance(self, call):
        i = next(j for j in INSTANCES if j not in self.model)
        args = {"step": (0.0, 1e-3), "gets": (0,), "sets": (0,), "getf": (1, self.vr["M"], 1),
                "enter": (0, 0.0, 0.0, 0, 0.0)}
        self.call(ERROR, call, i, *args.get(call, ()))  # a NULL instance: refused, no crash

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), on=st.booleans(),
          cats=st.lists(st.sampled_from(CATEGORIES), max_size=2, unique=True))
    def set_debug_logging(self, i, on, cats):
        i = self.live(i)
        # in Configuration Mode: the state machine's figure leaves it out of the super state
        # most calls belong to, and the text does not say; either answer is taken (the FMU:
        # fmi3OK), what it then does is checked as anywhere
        expected = {OK, ERROR} if self.model[i].life == CONFIG else OK
        if self.call(expected, "debug", i, int(on), len(cats), *cats).status != OK:
            return
        if not cats:
            self.enabled[i] = set(CATEGORIES) if on else set()
        elif on:
            self.enabled[i] |= set(cats)
        else:
            self.enabled[i] -= set(cats)

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), tol_defined=st.booleans(),
          tol=st.sampled_from([1e-10, 0.5, 0.3, 0.0, 1e-20, float("nan")]),
          start=st.sampled_from([0.0, 1.5, float("nan")]), stop_defined=st.booleans(),
          stop=st.sampled_from([1.0, 1e-3, 3.0, 0.0, -1.0, 2e4, float("inf")]))
    def enter(self, i, tol_defined, tol, start, stop_defined, stop):
        i = self.live(i)
        stop = start + stop * self.T_s
        m = self.model[i]
        self.call(m.expect_enter3(tol_defined, tol, start, stop_defined, stop), "enter", i,
                  int(tol_defined), tol, start, int(stop_defined), stop)
        self.check_values(i)

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES),
          which=st.sampled_from(["exit", "term", "reset", "cfg", "xcfg"]))
    def lifecycle(self, i, which):
        i = self.live(i)
        m = self.model[i]
        if which == "reset" and m.life == CONFIG:
            # as fmi3SetDebugLogging there (set_debug_logging): either answer is taken (the
            # FMU: fmi3OK, a new instance), and what follows is checked
            if self.call({OK, ERROR}, which, i).status == OK:
                m.reset()
                self.enabled[i] = set(self.enabled_at_start[i])
            self.check_values(i)
            return
        expected = {"exit": lambda: m.expect_exit(self.T_s), "term": m.expect_terminate,
                    "reset": m.reset, "cfg": lambda: m.expect_configuration(True),
                    "xcfg": lambda: m.expect_configuration(False)}[which]()
        if self.call(expected, which, i).status == OK and which == "reset":
            self.enabled[i] = set(self.enabled_at_start[i])
        self.check_values(i)

    @precondition(lambda self: any(m.life == INSTANTIATED for m in self.model.values()))
    @rule(stop=st.sampled_from([None, 1.0, 3.0]), tol=st.sampled_from([None, 1e-10, 0.5]))
    def start_a_run(self, stop, tol):
        """A valid enter and exit in a row: most sequences should get to run."""
        i = next(j for j, m in self.model.items() if m.life == INSTANTIATED)
        self.enter(i, tol is not None, tol or 0.0, 0.0, stop is not None, stop or 0.0)
        self.lifecycle(i, "exit")

    @precondition(lambda self: any(m.life == INSTANTIATED for m in self.model.values()))
    @rule(n=st.sampled_from(N_VALUES))
    def configure(self, n):
        """Configuration Mode in a row: enter, set N, exit."""
        i = next(j for j, m in self.model.items() if m.life == INSTANTIATED)
        self.lifecycle(i, "cfg")
        self.set_n(i, n, False)
        self.lifecycle(i, "xcfg")

    # -- values --------------------------------------------------------------------------------
    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), n=st.sampled_from(N_VALUES), wrong_nvalues=st.booleans())
    def set_n(self, i, n, wrong_nvalues):
        i = self.live(i)
        m = self.model[i]
        if wrong_nvalues:  # nValues 2 for one scalar reference
            self.call(ERROR, "setu", i, 1, self.vr["N"], 2, n, n)
        else:
            self.call(m.expect_set_n(n), "setu", i, 1, self.vr["N"], 1, n)
        self.check_values(i)

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), data=st.data(),
          nvalues=st.sampled_from([0, 0, 0, 0, 1, -1]))
    def set_float(self, i, data, nvalues):
        i = self.live(i)
        values = self.values
        names = data.draw(st.lists(st.sampled_from(list(values) + list(NOT_SETTABLE)),
                                   min_size=1, max_size=2))
        pairs = [(n, data.draw(st.sampled_from(values[n])) if n in values else 1.0)
                 for n in names]
        m = self.model[i]
        vrs, nv = self.refs(names)
        flat = [v for n, v in pairs for _ in range(self.n if n in ARRAYS else 1)]
        if nvalues:  # nValues that do not fit the references: refused, nothing changes
            expected, nv = ERROR, nv + nvalues
            flat = (flat + [0.0])[:nv]
        else:
            expected = m.expect_set_float([(n if n in values else None, v) for n, v in pairs])
        self.call(expected, "setf", i, len(vrs), *vrs, nv, *flat)
        self.check_values(i)

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), data=st.data(), nvalues=st.sampled_from([0, 0, 1, -1]))
    def get_float(self, i, data, nvalues):
        """A getter of scalars and arrays; a wrong nValues is fmi3Error."""
        i = self.live(i)
        names = data.draw(st.lists(st.sampled_from(list(self.outputs) + list(ARRAYS)
                                                   + ["time", "M", "tolerance"]),
                                   min_size=1, max_size=3))
        vrs, nv = self.refs(names)
        if self.model[i].life == CONFIG:
            return
        reply = self.call(ERROR if nvalues else OK, "getf", i, len(vrs), *vrs, nv + nvalues)
        if not nvalues:
            assert len(reply.values) == nv, f"{names}: {len(reply.values)} values for {nv}"

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES))
    def get_unknown_reference(self, i):
        i = self.live(i)
        if self.model[i].life != CONFIG:
            self.call(ERROR, "getf", i, 2, self.vr["M"], 99999, 2)

    # -- stepping ------------------------------------------------------------------------------
    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES),
          when=st.sampled_from(["now", "now", "now", "gap", "back", "nan", "behind", "ahead"]),
          h=st.sampled_from([1e-3, 0.13, 1.0, 3.0, 0.0, -1.0, float("nan"), float("inf"), 1e300]))
    def do_step(self, i, when, h):
        i = self.live(i)
        m = self.model[i]
        h = h * self.T_s
        tiny = 1e-13 * max(1.0, abs(m.time))  # within the FMU's 1e-12 relative slack
        t = {"now": m.time, "gap": m.time + 1e-4, "back": m.time - 1e-4, "nan": float("nan"),
             "behind": m.time - tiny, "ahead": m.time + tiny}[when]
        expected = m.expect_step3(t, h, self.T_s)
        before = self.snapshot(i) if DISCARD in expected else None
        reply = self.call(expected, "step", i, t, h)
        event, term, early, last = reply.values
        if reply.status in (OK, WARNING, DISCARD):
            assert (event, term, early) == ("0", "0", "0"), \
                f"step: eventHandlingNeeded, terminateSimulation, earlyReturn = {event, term, early}"
        if reply.status == OK:
            assert float(last) == t + h, f"lastSuccessfulTime {last} != {t + h!r}"
        elif reply.status == DISCARD:
            self.check("discard_time", float(last) == m.time,
                       f"Discard: lastSuccessfulTime {last} != the FMU's time {m.time!r}")
        m.after_step(reply.status, t, h)
        if reply.status == OK:
            out = self.snapshot(i)
            bad = {k: v for k, v in out.items() if not finite([v])}
            self.check("finite", not bad, f"a completed step gave non-finite outputs {bad}")
        elif reply.status == DISCARD:
            after = self.snapshot(i)
            changed = {k: (before[k], after[k]) for k in before if after[k] != before[k]}
            self.check("discard_outputs", not changed, f"a Discard changed (before, after) {changed}")
        self.check_values(i)

    @precondition(lambda self: any(m.life == STEP_COMPLETE for m in self.model.values()))
    @rule(h=st.sampled_from([1e-3, 0.13, 1.0]))
    def step_on(self, h):
        i = next(j for j, m in self.model.items() if m.life == STEP_COMPLETE)
        self.do_step(i, "now", h)

    @precondition(lambda self: any(m.life == STEP_COMPLETE for m in self.model.values()))
    @rule(h=st.sampled_from([1e-3, 0.13]), inputs=st.booleans())
    def run_on(self, h, inputs):
        """Three valid steps (with the port's inputs changed between them where it has them):
        sequences that get far into a run."""
        i = next(j for j, m in self.model.items() if m.life == STEP_COMPLETE)
        for k in range(3):
            if self.model[i].life != STEP_COMPLETE:
                return
            if inputs and "F_ext" in self.values:
                pairs = [("F_ext", self.values["F_ext"][k % 3]), ("v_drive", -3.59 * k)]
                expected = self.model[i].expect_set_float(pairs)
                self.call(expected, "setf", i, 2, self.vr["F_ext"], self.vr["v_drive"], 2,
                          *(v for _, v in pairs))
            self.do_step(i, "now", h)

    # -- FMU state (fuzz_state_rules.FMUStateRules) ---------------------------------------
    def states_refused(self, i):
        return self.model[i].life == CONFIG  # FMU State Settable only (fuzz3_oracle)

    def saved_outputs(self, i):
        return self.snapshot(i)

    def teardown(self):
        if self.worker.starts == self.worker_start:
            for i in list(self.model):
                self.worker.call("free", i)


def _run(kind, fmu_path, tmp_path, examples, steps=50):
    """``examples`` sequences on the FMU in a worker of ``kind`` ("python", or a compiled C
    worker's path)."""
    md = read_model_description(str(fmu_path))
    unzipdir = extract(str(fmu_path), unzipdir=str(tmp_path / "fmu"))
    worker = Worker3(kind, unzipdir, md.coSimulation.modelIdentifier, md.guid)
    F = FMI3Fuzzer
    F.worker = worker
    F.vr = {v.name: v.valueReference for v in md.modelVariables}
    F.n = int(next(v.start for v in md.modelVariables if v.name == "N"))
    worker.call("new", 0, 0, 0)
    T_s, M0 = worker.call("getf", 0, 2, F.vr["T_s"], F.vr["M"], 2).values
    F.T_s = float(T_s)
    F.defaults = {k: v for k, v in dict(DEFAULTS, M=float(M0)).items() if k in F.vr}
    F.values = {k: v for k, v in VALUES.items() if k in F.vr}
    F.outputs = [k for k in OUTPUTS if k in F.vr]
    worker.call("free", 0)
    try:
        run_state_machine_as_test(F, settings=settings(
            max_examples=examples, stateful_step_count=steps, deadline=None, derandomize=True,
            database=None, suppress_health_check=list(HealthCheck)))
    finally:
        worker.close()


def _kind(worker_kind, tmp_path):
    """"python" (fmpy's FMU3Slave), or the C worker compiled (a host with no Python in it)."""
    return "python" if worker_kind == "python" else compile_c_worker(tmp_path, "fuzz3_worker")


@pytest.mark.parametrize("worker_kind, examples", [("python", 300), ("c", 100)])
def test_fuzzed_fmi3_call_sequences_get_the_statuses_the_standard_asks_for(
        small_fmu3, tmp_path, worker_kind, examples):
    _run(_kind(worker_kind, tmp_path), small_fmu3, tmp_path, examples)


@pytest.mark.parametrize("worker_kind, examples", [("python", 200), ("c", 60)])
def test_fuzzed_fmi3_call_sequences_on_the_kinematic_port(small_drive_fmu3, tmp_path,
                                                          worker_kind, examples):
    _run(_kind(worker_kind, tmp_path), small_drive_fmu3, tmp_path, examples)


@pytest.mark.slow
@pytest.mark.parametrize("which, worker_kind, examples",
                         [("small_fmu3", "python", 2400), ("small_drive_fmu3", "python", 1200),
                          ("small_fmu3", "c", 1200), ("small_drive_fmu3", "c", 600)])
def test_thousands_of_fuzzed_fmi3_call_sequences(request, which, worker_kind, examples,
                                                 tmp_path):
    _run(_kind(worker_kind, tmp_path), request.getfixturevalue(which), tmp_path, examples)
