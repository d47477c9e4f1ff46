"""The FMU-state rules both stateful fuzzers share (test_fmu_fuzz.py for FMI 2.0,
test_fmu3_fuzz.py for FMI 3.0): get, set, free, serialize, corrupt and deserialize FMU states
on four slots and four byte buffers shared by the instances, each reply checked against what
the slot or buffer holds (a restored state gives back its outputs bit for bit), and freeing an
instance, whose states go with it.

A fuzzer that mixes this in has ``model`` (live instance -> its oracle), ``slots`` (slot ->
(owner, a copy of the oracle, the outputs read when it was saved); absent: NULL), ``buffers``
(buffer -> (oracle, outputs), or None: corrupt), ``live(i)``, ``call(expected, *words)`` and
``check_values(i)``, and answers the two hooks below.
"""
from __future__ import annotations

from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, precondition, rule

from fuzz_oracle import ERROR, OK

INSTANCES = (0, 1)
SLOTS = (0, 1, 2, 3)


class FMUStateRules(RuleBasedStateMachine):
    """The FMU-state rules (module docstring)."""

    def states_refused(self, i) -> bool:
        """Whether the FMU-state functions are refused in instance i's state (FMI 3.0's
        Configuration Mode); FMI 2.0 allows them everywhere."""
        return False

    def saved_outputs(self, i):
        """What is read, to compare bit for bit, when a state of instance i is saved and
        after it is restored."""
        raise NotImplementedError

    def forget_instance(self, i):
        """Instance i was freed: what the fuzzer knows of it goes (a subclass that keeps more
        of it extends this)."""
        del self.model[i]

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES))
    def free(self, i):
        i = self.live(i)
        self.call(OK, "free", i)
        self.forget_instance(i)
        for s, (owner, _, _) in list(self.slots.items()):
            if owner == i:  # its states went with it, and a host forgets them (using them
                del self.slots[s]  # after is a use after free, their memory reused)
                self.call(OK, "forget", 0, s)

    def _state_slot(self, s, live_slot):
        """Slot s, or with ``live_slot`` mostly a slot that holds a state."""
        return sorted(self.slots)[s % len(self.slots)] if live_slot and self.slots else s

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), s=st.sampled_from(SLOTS))
    def get_state(self, i, s):
        i = self.live(i)
        if self.states_refused(i):
            self.call(ERROR, "gets", i, s)
            return
        self.call(OK, "gets", i, s)  # a live state in the slot is overwritten (freed)
        self.slots[s] = (i, self.model[i].copy(), self.saved_outputs(i))

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), s=st.sampled_from(SLOTS), live_slot=st.booleans())
    def set_state(self, i, s, live_slot):
        i = self.live(i)
        s = self._state_slot(s, live_slot)
        if s not in self.slots or self.states_refused(i):  # NULL (never taken, or freed)
            self.call(ERROR, "sets", i, s)
            self.check_values(i)
            return
        _, saved, outputs = self.slots[s]
        self.call(OK, "sets", i, s)
        self.model[i] = saved.copy()
        self.check_values(i)
        got = self.saved_outputs(i)
        changed = {k: (outputs[k], got[k]) for k in outputs if got[k] != outputs[k]}
        assert not changed, f"a restored state gives other outputs (saved, got) {changed}"

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), s=st.sampled_from(SLOTS))
    def free_state(self, i, s):
        i = self.live(i)
        if self.states_refused(i):  # a NULL state there: the call may be ignored
            self.call(ERROR if s in self.slots else {OK, ERROR}, "frees", i, s)
            return
        self.call(OK, "frees", i, s)
        self.slots.pop(s, None)  # a NULL slot: ignored; a live one: freed, NULL

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), s=st.sampled_from(SLOTS), b=st.sampled_from(SLOTS),
          live_slot=st.booleans())
    def serialize_state(self, i, s, b, live_slot):
        i = self.live(i)
        s = self._state_slot(s, live_slot)
        if s not in self.slots or self.states_refused(i):
            self.call(ERROR, "ser", i, s, b)
            return
        self.call(OK, "ser", i, s, b)
        self.buffers[b] = self.slots[s][1:]

    @rule(b=st.sampled_from(SLOTS))
    def corrupt_buffer(self, b):
        if b in self.buffers:
            self.call(OK, "cut", 0, b)
            self.buffers[b] = None

    @precondition(lambda self: self.model)
    @rule(i=st.sampled_from(INSTANCES), b=st.sampled_from(SLOTS), s=st.sampled_from(SLOTS))
    def deserialize_state(self, i, b, s):
        i = self.live(i)
        if b not in self.buffers:
            return
        if self.buffers[b] is None or self.states_refused(i):
            self.call(ERROR, "deser", i, b, s)  # the slot keeps what it had
            return
        self.call(OK, "deser", i, b, s)
        self.slots[s] = (i, *self.buffers[b])
