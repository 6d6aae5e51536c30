"""The safety state machine: the one table, its guards, and invariants over random event sequences."""
from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from support.daemon_rig import DaemonRig, short_move

from daemon.operator import FaultRecord
from daemon.safety import LATCHED, POWERED, TRANSITIONS, Event, SafetyMachine, State

OPERATOR = (Event.START, Event.STOP, Event.HOME, Event.RUN, Event.RESET, Event.ESTOP)


def test_every_pair_is_either_in_the_table_or_refused_without_a_change():
    for state, event in itertools.product(State, Event):
        m = SafetyMachine(state=state, stop_category=2 if state is State.STOPPING else None)
        tr = m.handle(event, homed=(True, True, True))
        if (state, event) in TRANSITIONS:
            assert tr.accepted and m.state is TRANSITIONS[(state, event)] or (
                event is Event.STOPPED and m.state is State.ENABLED)
        else:
            assert not tr.accepted and m.state is state and tr.message, (state, event)


def test_reset_leads_only_to_disabled_and_only_from_latched_states():
    targets = {TRANSITIONS[k] for k in TRANSITIONS if k[1] is Event.RESET}
    assert targets == {State.DISABLED}
    assert {k[0] for k in TRANSITIONS if k[1] is Event.RESET} == set(LATCHED)


def test_reset_is_refused_while_a_cause_is_present():
    m = SafetyMachine(state=State.FAULT)
    tr = m.handle(Event.RESET, causes_present=("the EMERGENCY button is still pressed",))
    assert not tr.accepted and m.state is State.FAULT and "EMERGENCY" in tr.message


def test_run_needs_every_joint_homed():
    m = SafetyMachine(state=State.ENABLED)
    tr = m.handle(Event.RUN, homed=(True, False, True))
    assert not tr.accepted and "2" in tr.message and "home" in tr.message
    assert m.handle(Event.RUN, homed=(True, True, True)).after is State.RUNNING


def test_category1_stop_ends_in_fault_category2_in_enabled():
    m = SafetyMachine(state=State.RUNNING)
    m.latch(FaultRecord(0.0, 1, "following_error", 1, "x", 2))
    assert m.state is State.STOPPING
    assert m.handle(Event.STOPPED).after is State.FAULT
    m = SafetyMachine(state=State.RUNNING)
    m.handle(Event.STOP)
    assert m.handle(Event.STOPPED).after is State.ENABLED


def test_refusals_say_what_to_do():
    m = SafetyMachine(state=State.FAULT)
    m.faults.append(FaultRecord(0.0, 1, "following_error", 1, "x", 2))
    assert m.handle(Event.START).message == "state FAULT (following error, joint 2): run scorbotctl reset"
    assert "start" in SafetyMachine().handle(Event.RUN).message


events = st.lists(st.sampled_from(list(Event)), max_size=60)
homed_flags = st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans()), min_size=60, max_size=60)


@given(events, homed_flags, st.lists(st.booleans(), min_size=60, max_size=60))
@settings(max_examples=300, deadline=None)
def test_random_sequences_keep_the_invariants(seq, homed, cause_present):
    m = SafetyMachine()
    reset_since_latch = True
    started_since_reset = True
    for ev, h, cause in zip(seq, homed, cause_present):
        if ev is Event.STOPPED and m.state is State.STOPPING and m.stop_category is None:
            continue
        before = m.state
        if ev in (Event.FAULT0, Event.FAULT1):
            cat = 0 if ev is Event.FAULT0 else 1
            tr = m.latch(FaultRecord(0.0, 0, "driver_io" if cat == 0 else "following_error", cat, "test"))
        else:
            tr = m.handle(ev, homed=h, causes_present=("cause",) if cause else ())
        after = m.state
        if after is State.RUNNING and before is not State.RUNNING:
            assert all(h), "RUNNING without every joint homed"
        if after in LATCHED:
            reset_since_latch = started_since_reset = False
        if ev is Event.RESET and tr.accepted:
            assert after is State.DISABLED and not cause
            reset_since_latch = True
        if ev in (Event.START, Event.COMMISSION) and tr.accepted:   # the operator's explicit power-on
            assert reset_since_latch
            started_since_reset = True
        if after in POWERED:
            assert reset_since_latch and started_since_reset, "motion out of FAULT/ESTOP without reset + start"
        if before in LATCHED and after not in LATCHED:
            assert ev is Event.RESET and after is State.DISABLED


@given(st.lists(st.sampled_from(["start", "stop", "home", "run", "reset", "estop"]), min_size=1, max_size=8),
       st.integers(min_value=0, max_value=20))
@settings(max_examples=12, deadline=None)
def test_random_operator_requests_through_the_loop_never_move_out_of_a_fault(kinds, gap):
    rig = DaemonRig(absolute=False, initial_q=(-0.3, 0.2, -0.6))
    try:
        latched_seen = False
        started_after = False
        for kind in kinds:
            kw = {"trajectory": short_move(rig), "controller": "pd"} if kind == "run" else {}
            reply = rig.request(kind, **kw)
            if kind == "run":
                assert not reply.ok or all(rig.loop.status().homed)
            if kind == "start" and reply.ok:
                started_after = True
            for _ in range(gap + 1):
                rig.cycles(1)
                st_ = rig.state
                if st_ in LATCHED:
                    latched_seen, started_after = True, False
                if st_ in POWERED and latched_seen:
                    assert started_after
                if st_ in LATCHED or st_ is State.DISABLED:
                    assert rig.sim.applied == (0.0, 0.0, 0.0)
            if kind == "reset" and reply.ok and reply.data.get("changed") is not False:
                assert rig.state is State.DISABLED      # (changed False: nothing was latched, nothing changes)
    finally:
        rig.close()


def test_a_repeat_while_stopping_is_not_a_new_fault_but_a_different_one_escalates():
    m = SafetyMachine(state=State.RUNNING)
    m.latch(FaultRecord(0.0, 1, "soft_limit", 1, "joint 1 beyond", 1))
    assert m.state is State.STOPPING
    tr = m.latch(FaultRecord(0.01, 2, "soft_limit", 1, "joint 1 still beyond", 1))
    assert not tr.accepted and m.state is State.STOPPING and len(m.faults) == 1
    m.latch(FaultRecord(0.02, 3, "soft_limit", 1, "joint 2 beyond", 2))      # another joint
    assert m.state is State.FAULT
    m = SafetyMachine(state=State.RUNNING)
    m.latch(FaultRecord(0.0, 1, "soft_limit", 1, "joint 1 beyond", 1))
    m.latch(FaultRecord(0.01, 2, "following_error", 1, "joint 3", 3))
    assert m.state is State.FAULT
