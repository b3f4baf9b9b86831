"""pressure_node with ``backend: labjack`` and config/hardware.yaml, over a scripted T7: the
sensor volts become /pressure/measured, the duty the node publishes is what the valve lines
get, a lost T7 is reported and recovered, and shutdown leaves the valves in the safe state."""
from __future__ import annotations

import pytest
from conftest import ROOT, wait_until
from fakes.rig import child_env, diag, read_json, write_json

pytestmark = pytest.mark.graph
OFFSET_PA, GAIN = 101325.0, 500.0          # config/hardware.yaml


def test_pressure_node_on_labjack(procs, probe, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float32MultiArray
    scen, st = tmp_path / 't7.json', tmp_path / 'state.json'
    write_json(scen, plugged=True, ain={'0': 0.2})            # 100 Pa gauge
    env = child_env(INFLASENSE_FAKE_T7=str(scen), INFLASENSE_FAKE_T7_STATE=str(st))
    probe.subscribe('/pressure/measured', FluidPressure)
    probe.subscribe('/valves/duty', Float32MultiArray)
    probe.subscribe('/diagnostics', DiagnosticArray)
    node = procs.node('inflasense_pressure.node', '--params-file',
                      str(ROOT / 'src/inflasense_bringup/config/hardware.yaml'), env=env)
    wait_until(lambda: probe.count('/pressure/measured') >= 20, 60,
               lambda: f'/pressure/measured; node said:\n{node.output}')
    p = probe.messages('/pressure/measured')[-1].fluid_pressure
    assert p == pytest.approx(OFFSET_PA + GAIN * 0.2)
    wait_until(lambda: read_json(st).get('pwm_hz'), 10, 'the T7 PWM clock running')
    assert read_json(st)['pwm_hz'] == pytest.approx(100.0)      # 1 / pwm_period_s

    # ask for more pressure than there is: the node opens the inlet; the line follows
    pub = probe.node.create_publisher(FluidPressure, '/pressure/setpoint', 10)

    def inlet_open():
        pub.publish(FluidPressure(fluid_pressure=OFFSET_PA + 180.0))
        duty = probe.messages('/valves/duty')
        return duty and duty[-1].data[0] > 0.05 and read_json(st)['duty']['0'] > 0.05
    wait_until(inlet_open, 20, lambda: f'the inlet valve to open: {read_json(st)}', poll=0.05)
    last = probe.messages('/valves/duty')[-1].data
    assert read_json(st)['duty']['0'] == pytest.approx(last[0], abs=0.35)   # follows at 100 Hz

    write_json(scen, plugged=False, ain={'0': 0.2})
    wait_until(lambda: diag(probe, 'pressure_node').get('connected') == 'False', 20,
               lambda: f'connected False in /diagnostics: {diag(probe, "pressure_node")}')
    assert node.popen.poll() is None
    write_json(scen, plugged=True, ain={'0': 0.3})
    wait_until(lambda: probe.messages('/pressure/measured')[-1].fluid_pressure
               == pytest.approx(OFFSET_PA + GAIN * 0.3), 30, 'pressure after the T7 is back')

    node.stop()
    assert node.ended_cleanly(), node.output[-3000:]
    final = read_json(st)['duty']
    assert final['0'] == 0.0 and final['2'] == 1.0          # inlet closed, outlet venting
