"""The lockstep rule of the simulator: how far the plant and /clock may go given the reports."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from inflasense_common.lockstep import (
    LEFT_NS,
    NO_LEAD,
    LockstepBarrier,
    PendingSteps,
    Progress,
    StampQueue,
    parse_report,
)

MS = 1_000_000
T0 = 1_000 * MS


def barrier(**progress: Progress) -> LockstepBarrier:
    b = LockstepBarrier(progress, T0)
    for name, p in progress.items():
        b.update(name, p)
    return b


def test_nothing_starts_before_every_participant_reported():
    b = LockstepBarrier(['camera_node', '/pressure_node'], T0)
    assert b.missing() == ['camera_node', 'pressure_node']
    b.update('pressure_node', Progress(0, 0, NO_LEAD, True))
    b.update('someone_else', Progress(0))
    assert b.missing() == ['camera_node']
    assert b.sim_state_readers() == 1


def test_pressure_loop_gates_the_plant_at_its_undecided_step():
    """state_lead 0: the plant computes the state of the instant the loop acts at next, and no
    state after it until that step's duty is out."""
    b = barrier(pressure_node=Progress(T0 + 10 * MS, 0, NO_LEAD))
    assert b.state_horizon() == T0 + 10 * MS
    assert b.clock_allows(T0 + 10 * MS)          # its step at 10 ms needs that clock
    b.update('pressure_node', Progress(T0 + 20 * MS, 0, NO_LEAD))
    assert b.state_horizon() == T0 + 20 * MS


def test_controller_holds_the_clock_at_the_instant_its_answer_is_for():
    """A 50 Hz controller whose step at t answers for t + 20 ms: /clock may show t + 15 ms while
    the step at t waits for its estimate, but not t + 20 ms."""
    t = T0 + 100 * MS
    b = barrier(elongation_ctrl_node=Progress(t, NO_LEAD, 20 * MS))
    assert b.state_horizon() == float('inf')
    assert b.clock_allows(t + 15 * MS)
    assert not b.clock_allows(t + 20 * MS)
    assert b.blocking(t, t + 20 * MS) == ['elongation_ctrl_node']
    b.update('elongation_ctrl_node', Progress(t + 20 * MS, NO_LEAD, 20 * MS))
    assert b.clock_allows(t + 20 * MS) and not b.clock_allows(t + 40 * MS)


def test_sensors_bound_how_far_the_plant_runs_ahead_and_the_strictest_wins():
    frame = T0 + 40 * MS
    b = barrier(camera_node=Progress(frame + 1, 40 * MS, NO_LEAD),
                estimator_node=Progress(T0 + 1, 100 * MS, NO_LEAD),
                pressure_node=Progress(T0 + 200 * MS, 0, NO_LEAD))
    assert b.state_horizon() == frame + 1 + 40 * MS
    assert b.blocking(frame + 41 * MS, T0) == ['camera_node']


def test_reports_below_the_start_count_as_the_start_and_never_go_back():
    b = barrier(camera_node=Progress(0, 40 * MS, NO_LEAD))
    assert b.state_horizon() == T0 + 40 * MS
    b.update('camera_node', Progress(T0 + 60 * MS, 40 * MS, NO_LEAD))
    b.update('camera_node', Progress(0, 40 * MS, NO_LEAD))      # a stale copy of its join
    assert b.state_horizon() == T0 + 100 * MS
    # a respawned node joins again: it goes on from the simulator's present
    b.update('camera_node', Progress(0, 40 * MS, NO_LEAD), T0 + 500 * MS)
    assert b.state_horizon() == T0 + 540 * MS


def test_a_respawned_node_releases_what_waited_for_its_lost_messages_and_nothing_else():
    """features_node dies holding frames: the estimator, which waited for their features, goes
    on from the instant the new features_node joins; a controller reading the estimates and a
    sensor beside the chain keep their own progress."""
    lead = 100 * MS
    b = barrier(camera_node=Progress(T0 + 200 * MS, 80 * MS, NO_LEAD, True),
                features_node=Progress(T0 + 100 * MS, lead, NO_LEAD),
                estimator_node=Progress(T0 + 90 * MS, lead, NO_LEAD),
                tof_node=Progress(T0 + 150 * MS, lead, NO_LEAD, True),
                elongation_ctrl_node=Progress(T0 + 80 * MS, NO_LEAD, 20 * MS))
    b.link({'camera_node': ['features_node'], 'features_node': ['estimator_node'],
            'estimator_node': ['elongation_ctrl_node'], 'tof_node': ['elongation_ctrl_node']})
    assert b.downstream('camera_node') == ['features_node', 'estimator_node',
                                           'elongation_ctrl_node']
    assert b.state_horizon() == T0 + 190 * MS              # the estimator holds the plant
    released = b.update('features_node', Progress(0, lead, NO_LEAD), T0 + 190 * MS)
    assert released == ['estimator_node']
    assert b.progress['features_node'].next_ns == T0 + 190 * MS
    assert b.progress['estimator_node'].next_ns == T0 + 190 * MS
    assert b.progress['elongation_ctrl_node'].next_ns == T0 + 80 * MS
    assert b.progress['tof_node'].next_ns == T0 + 150 * MS
    assert b.state_horizon() == T0 + 250 * MS              # now the ToF bounds it
    # the estimator's later reports of older features do not take it back
    b.update('estimator_node', Progress(T0 + 95 * MS, lead, NO_LEAD))
    assert b.progress['estimator_node'].next_ns == T0 + 190 * MS
    # an ordinary report (no join) releases nobody
    assert b.update('camera_node', Progress(T0 + 220 * MS, 80 * MS, NO_LEAD, True)) == []


def test_a_participant_that_left_constrains_nothing():
    b = barrier(setpoint_sequence=Progress(LEFT_NS, NO_LEAD, 20 * MS),
                pressure_node=Progress(T0 + 10 * MS, 0, NO_LEAD))
    assert b.clock_allows(T0 + 10_000 * MS)
    assert b.blocking(T0 + 20 * MS, T0) == ['pressure_node']


def test_parse_report_reads_the_values_and_refuses_a_malformed_one():
    kv = SimpleNamespace
    msg = SimpleNamespace(name='/camera_node', values=[
        kv(key='next_ns', value='12'), kv(key='state_lead_ns', value='40'),
        kv(key='clock_lead_ns', value='-1'), kv(key='sim_state', value='1')])
    assert parse_report(msg) == ('camera_node', Progress(12, 40, -1, True))
    msg.values = msg.values[1:]
    with pytest.raises(ValueError, match='camera_node.*next_ns'):
        parse_report(msg)


def test_the_start_waits_until_every_writer_matched_every_reader_there_is():
    b = barrier(camera_node=Progress(0, 40 * MS, NO_LEAD, True,
                                     (('/camera/image_raw', 1), ('/camera/camera_info', 0))))
    seen = {'/camera/image_raw': 2, '/camera/camera_info': 0}
    assert b.unmatched(seen.get) == ['camera_node /camera/image_raw 1/2']
    seen['/camera/image_raw'] = 1
    assert b.unmatched(seen.get) == []


class _FakeNode:
    def __init__(self, name: str) -> None:
        self.name = name
        self.callbacks = []

    def get_name(self) -> str:
        return self.name

    def create_subscription(self, _type, _topic, callback, _qos):
        self.callbacks.append(callback)


def _report(name: str, next_ns: int, clock_lead_ns: int, **answers: str):
    kv = SimpleNamespace
    return SimpleNamespace(name=name, values=[
        kv(key='next_ns', value=str(next_ns)), kv(key='state_lead_ns', value='-1'),
        kv(key='clock_lead_ns', value=str(clock_lead_ns)),
        *(kv(key=k, value=v) for k, v in answers.items())])


def test_a_gate_steps_once_the_commands_meant_for_the_instant_came_with_their_report():
    from inflasense_common.lockstep import SIM_EPOCH_NS, LockstepGate, on_sim_time
    node = _FakeNode('pressure_node')
    changes = []
    gate = LockstepGate(node, on_change=lambda: changes.append(1))
    (on_report,) = node.callbacks
    t = SIM_EPOCH_NS + 1000 * MS
    # the controller's step at t - 20 ms is done: its answer takes effect at t
    on_report(_report('elongation_ctrl_node', t, 20 * MS, pressure_setpoint_pa='101500.0'))
    assert changes == [1] and gate.supplies('pressure_setpoint_pa')
    assert gate.allows(t + 10 * MS) and not gate.allows(t + 20 * MS)
    assert gate.take('pressure_setpoint_pa', t - 1) == []
    assert gate.take('pressure_setpoint_pa', t) == [(t, '101500.0')]
    assert gate.take('pressure_setpoint_pa', t) == []          # handed out once
    on_report(_report('elongation_ctrl_node', t, 20 * MS, pressure_setpoint_pa='0'))
    assert changes == [1]                                       # a repeat changes nothing
    on_report(_report('pressure_node', 0, 0))                   # its own: not a constraint
    on_report(_report('camera_node', 0, -1))                    # no clock lead: ignored
    assert gate.allows(t + 10 * MS)
    assert on_sim_time(t) and not on_sim_time(1_797_000_000 * 10 ** 9) and not on_sim_time(0)


def test_stamp_queue_hands_out_inputs_in_stamp_order_up_to_the_step():
    q = StampQueue()
    for stamp, v in ((30, 'c'), (10, 'a'), (20, 'b'), (20, 'b2'), (50, 'e')):
        q.push(stamp, v)
    assert q.take(5) == []
    assert q.take(20) == [(10, 'a'), (20, 'b'), (20, 'b2')]
    q.push(40, 'd')          # late but before the next step
    assert q.take(45) == [(30, 'c'), (40, 'd')]
    assert len(q) == 1 and q.take(10**9) == [(50, 'e')] and len(q) == 0


def test_pending_steps_queue_every_instant_once_and_fall_due_after_the_wait():
    p = PendingSteps(10 * MS, wait_s=0.05)
    assert not p and p.head_ns is None and not p.overdue()
    p.add_due(T0 + 25 * MS)            # the grid starts at the first multiple up to now
    p.add_due(T0 + 25 * MS)            # nothing twice
    p.add_due(T0 + 40 * MS)            # a skipped /clock tick loses no step
    got = []
    while p:
        got.append(p.pop())
    assert got == [T0 + 20 * MS, T0 + 30 * MS, T0 + 40 * MS]
    p.add_due(T0 + 50 * MS)
    assert p.head_ns == T0 + 50 * MS and not p.overdue()
    deadline = time.monotonic() + 5.0
    while not p.overdue() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert p.overdue()
