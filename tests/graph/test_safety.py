"""Safety of pressure_node with the real processes running (sim_node + pressure_node): the
pressure limit, the watchdogs, the latched e-stop and the safe valves on SIGINT/SIGTERM.

The test process plays the elongation controller: it publishes /pressure/setpoint at 50 Hz
from a timer of the probe node."""
from __future__ import annotations

import math
import signal
import threading
import time

import pytest
from conftest import ROOT, wait_until

from inflasense_common.contract import P_ATM_PA, TOPICS

pytestmark = pytest.mark.graph

PARAMS = str(ROOT / 'src' / 'inflasense_bringup' / 'config' / 'sim.yaml')
SAFE = (0.0, 1.0)
PROBE_DEPTH = 100
#: the most /valves/duty messages that can be under way at once: the depth of pressure_node's
#: writer and of the probe's reader
IN_FLIGHT = TOPICS['/valves/duty'].depth + PROBE_DEPTH


class SetpointSource:
    """Publishes a (changeable) absolute pressure setpoint at 50 Hz from the probe node."""

    def __init__(self, probe, gauge_pa: float | None = None) -> None:
        from sensor_msgs.msg import FluidPressure

        from inflasense_common.contract import qos
        self._msg_cls = FluidPressure
        self._pub = probe.node.create_publisher(FluidPressure, '/pressure/setpoint',
                                                qos('/pressure/setpoint'))
        self._lock = threading.Lock()
        self.gauge_pa = gauge_pa
        self.last_sent = 0.0
        self._timer = probe.node.create_timer(0.02, self._tick)

    def _tick(self) -> None:
        with self._lock:
            g = self.gauge_pa
        if g is None:
            return
        m = self._msg_cls(fluid_pressure=P_ATM_PA + g)
        self._pub.publish(m)
        self.last_sent = time.monotonic()

    def set(self, gauge_pa: float | None) -> None:
        with self._lock:
            self.gauge_pa = gauge_pa


def _duties(probe):
    return [tuple(m.data) for m in probe.messages('/valves/duty')]


def _gauge(probe, topic):
    return [m.fluid_pressure - P_ATM_PA for m in probe.messages(topic)]


def start_loop(procs, probe, *params: str):
    """sim_node (control scenario) and pressure_node (sim backend), both up and talking."""
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float32MultiArray
    probe.subscribe('/valves/duty', Float32MultiArray, qos=PROBE_DEPTH)
    probe.subscribe('/pressure/measured', FluidPressure, qos=100)
    probe.subscribe('/sim/pressure', FluidPressure, qos=100)
    sim = procs.node('inflasense_sim.node', '--params-file', PARAMS, name='sim_node')
    pn = procs.node('inflasense_pressure.node', '--params-file', PARAMS, *params,
                    name='pressure_node')
    wait_until(lambda: probe.count('/pressure/measured') > 20 and probe.count('/valves/duty')
               > 20, 40,
               lambda: 'pressure_node to measure and publish duties\n' + pn.output[-1500:])
    return sim, pn


def test_setpoint_above_the_limit_is_clamped_and_the_limit_never_crossed(procs, probe):
    _, pn = start_loop(procs, probe, '-p', 'max_pressure_gauge_pa:=250.0')
    src = SetpointSource(probe, 5000.0)      # far above the limit
    wait_until(lambda: max(_gauge(probe, '/sim/pressure')[-50:], default=0.0) > 190.0, 30,
               'the pressure to rise to the clamped setpoint (210 Pa)')
    n0 = probe.count('/sim/pressure')
    wait_until(lambda: probe.count('/sim/pressure') > n0 + 600, 20, '3 s more of the sim')
    truth = _gauge(probe, '/sim/pressure')
    meas = _gauge(probe, '/pressure/measured')
    assert max(truth) < 250.0 and max(meas) < 250.0
    assert abs(sum(truth[-200:]) / 200 - 210.0) < 10.0      # regulated at limit - margin
    pn.wait_for_output('clamped to the limit 210.0 Pa', 5)
    # out-of-range commands are refused with a (throttled) log line; nothing else changes
    src.set(math.nan)
    pn.wait_for_output('/pressure/setpoint refused', 10)
    src.set(-2.0 * P_ATM_PA)                                  # negative absolute pressure
    pn.wait_for_output('negative absolute pressure', 10)
    assert max(_gauge(probe, '/sim/pressure')) < 250.0


def test_watchdog_vents_when_the_setpoints_stop(procs, probe):
    _, pn = start_loop(procs, probe)
    src = SetpointSource(probe, 150.0)
    wait_until(lambda: min(_gauge(probe, '/sim/pressure')[-20:], default=0.0) > 130.0, 30,
               'the pressure to reach 150 Pa')
    assert _duties(probe)[-1] != SAFE
    src.set(None)                                              # the stream stops
    t_stop = src.last_sent
    n0 = probe.count('/valves/duty')
    wait_until(lambda: SAFE in _duties(probe)[n0:], 5, 'the safe duty')
    t_safe = next(t for t, m in probe.received['/valves/duty'][n0:] if tuple(m.data) == SAFE)
    # setpoint_timeout_s 0.5 in the sim profile; slack for a loaded machine
    assert t_safe - t_stop < 0.5 + 0.4
    assert t_safe - t_stop > 0.3                              # not before its timeout
    pn.wait_for_output('run -> stale_setpoint', 5)
    wait_until(lambda: _gauge(probe, '/sim/pressure')[-1] < 40.0, 20, 'the actuator to vent')
    assert all(d == SAFE for d in _duties(probe)[-20:])


def test_watchdog_vents_when_the_measurement_stops(procs, probe):
    sim, pn = start_loop(procs, probe)
    SetpointSource(probe, 150.0)
    wait_until(lambda: min(_gauge(probe, '/sim/pressure')[-20:], default=0.0) > 130.0, 30,
               'the pressure to reach 150 Pa')
    sim.stop()                                                 # no /sim/state any more
    n0 = probe.count('/valves/duty')
    pn.wait_for_output('-> stale_measurement', 10)
    wait_until(lambda: SAFE in _duties(probe)[n0:], 10, 'the safe duty')
    k = _duties(probe).index(SAFE, n0)
    wait_until(lambda: probe.count('/valves/duty') > k + 30, 10, 'more duties')
    assert all(d == SAFE for d in _duties(probe)[k:]), pn.output[-1500:]


def test_estop_vents_and_latches_until_reset(procs, probe):
    from std_srvs.srv import Trigger
    _, pn = start_loop(procs, probe)
    SetpointSource(probe, 150.0)
    wait_until(lambda: min(_gauge(probe, '/sim/pressure')[-20:], default=0.0) > 130.0, 30,
               'the pressure to reach 150 Pa')

    def call(name):
        cli = probe.node.create_client(Trigger, f'/pressure_node/{name}')
        wait_until(lambda: cli.service_is_ready(), 10, f'service {name}')
        fut = cli.call_async(Trigger.Request())
        wait_until(fut.done, 10, f'{name} response')
        return fut.result()
    res = call('emergency_stop')
    assert res.success
    n0 = probe.count('/valves/duty')
    wait_until(lambda: probe.count('/valves/duty') > n0 + IN_FLIGHT + 200, 10, '3 s of duties')
    # duties published before the stop may still be on their way when the response is in, but
    # no more than the writer's and the reader's histories hold; every later one is safe:
    # setpoints kept coming all along, ignored; the valves stay safe, the actuator vents
    assert all(d == SAFE for d in _duties(probe)[n0 + IN_FLIGHT:]), pn.output[-1500:]
    wait_until(lambda: _gauge(probe, '/sim/pressure')[-1] < 40.0, 20, 'the actuator to vent')
    pn.wait_for_output('run -> estop', 5)
    res = call('reset')
    assert res.success and 'cleared' in res.message
    wait_until(lambda: min(_gauge(probe, '/sim/pressure')[-20:], default=0.0) > 130.0, 30,
               'the loop to run again after the reset')


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_shutdown_leaves_the_valves_safe(procs, probe, sig):
    _, pn = start_loop(procs, probe)
    SetpointSource(probe, 150.0)
    wait_until(lambda: any(d[0] > 0.0 for d in _duties(probe)[-20:]), 30, 'the inlet to work')
    pn.signal(sig)
    wait_until(lambda: pn.popen.poll() is not None, 15, 'pressure_node to exit')
    assert pn.ended_cleanly(), pn.output[-2000:]
    # the stream has gone quiet (no message in flight any more)
    wait_until(lambda: time.monotonic() - probe.received['/valves/duty'][-1][0] > 0.3, 5,
               'the duty stream to end')
    d = _duties(probe)
    assert d[-1] == SAFE, d[-5:]
