"""Security: the command surface of the running sim graph, from the ROS graph itself.

Every subscription and service of every node of ``inflasense launch sim`` is listed with the
rclpy graph API. Commands are taken only on /elongation/setpoint (elongation_ctrl_node),
/pressure/setpoint (pressure_node) and pressure_node's ~/emergency_stop and ~/reset; the other
subscriptions are the graph's own data flow and, in lockstep, its sim time (/clock for every
node but sim_node, the participants' reports for sim_node and the controllers' reports for the
two loops); every node has the
standard ROS parameter services, whose parameters are read-only (set_parameters is refused).
Out-of-range setpoints are refused or clamped: the pressure never exceeds the limit.
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import pytest
from conftest import wait_until
from helpers.reliability_model import sim_model

from inflasense_common.contract import P_ATM_PA

pytestmark = pytest.mark.graph

NODES = ('sim_node', 'camera_node', 'features_node', 'estimator_node', 'tof_node', 'mocap_node',
         'pressure_node', 'elongation_ctrl_node', 'setpoint_sequence')
# what each node subscribes to: the commands, then the graph's own data flow
COMMANDS = {'elongation_ctrl_node': {'/elongation/setpoint'},
            'pressure_node': {'/pressure/setpoint'}}
DATA_FLOW = {'sim_node': {'/valves/duty'}, 'camera_node': {'/sim/state'},
             'features_node': {'/camera/image_raw'}, 'estimator_node': {'/features'},
             'tof_node': {'/sim/state'}, 'mocap_node': {'/sim/state'},
             'pressure_node': {'/sim/state'},
             # the camera feedback with its image's quality and covariance (the guard)
             'elongation_ctrl_node': {'/estimate/position', '/estimate/quality',
                                      '/estimate/pose'},
             'setpoint_sequence': {'/estimate/position'}}   # waits for the first estimate
# lockstep (the sim profile's default): the simulated time
ANSWERS = '/sim/lockstep/answers'
SIM_TIME = {n: {'/clock'} for n in NODES if n != 'sim_node'} | {
    'sim_node': {'/sim/lockstep', ANSWERS}, 'pressure_node': {'/clock', ANSWERS},
    'elongation_ctrl_node': {'/clock', ANSWERS}}
PARAM_SERVICES = {'describe_parameters', 'get_parameter_types', 'get_parameters',
                  'list_parameters', 'set_parameters', 'set_parameters_atomically',
                  'get_type_description'}
COMMAND_SERVICES = {'pressure_node': {'emergency_stop', 'reset'}}
LIMIT_PA = 400.0       # config/sim.yaml: pressure_node max_pressure_gauge_pa


@pytest.fixture(scope='module')
def model_path(tmp_path_factory) -> Path:
    return sim_model(tmp_path_factory.mktemp('model'))


def test_command_surface_of_the_sim_graph(procs, probe, model_path):
    from geometry_msgs.msg import PointStamped
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from sensor_msgs.msg import FluidPressure

    from inflasense_common.contract import qos
    probe.subscribe('/sim/pressure', FluidPressure, qos=100)
    p = procs.cli('launch', 'sim', '-p', f'estimator_node.model_path:={model_path}',
                  '-p', 'setpoint_sequence.start_delay_s:=1000.0')
    g = probe.node

    def names() -> set[str]:
        return {n for n, ns in g.get_node_names_and_namespaces() if ns == '/'}
    wait_until(lambda: set(NODES) <= names(), 90, lambda: 'every node of the sim graph\n'
               + '\n'.join(p.lines[-20:]))
    # a node's endpoints are announced a little after the node itself
    wait_until(lambda: all(len(g.get_service_names_and_types_by_node(n, '/')) >= 6
                           for n in NODES), 30, 'the services of every node')
    wait_until(lambda: all({t for t, _ in g.get_subscriber_names_and_types_by_node(n, '/')}
                           >= COMMANDS.get(n, set()) | DATA_FLOW[n] | SIM_TIME[n]
                           for n in NODES), 30,
               'the subscriptions of every node')
    surface = {}
    for n in NODES:
        subs = {t for t, _ in g.get_subscriber_names_and_types_by_node(n, '/')}
        srvs = {s for s, _ in g.get_service_names_and_types_by_node(n, '/')}
        assert subs == COMMANDS.get(n, set()) | DATA_FLOW[n] | SIM_TIME[n], (n, subs)
        own = {s.rsplit('/', 1)[1] for s in srvs if s.startswith(f'/{n}/')}
        assert {s for s in srvs if not s.startswith(f'/{n}/')} == set(), (n, srvs)
        assert own - PARAM_SERVICES == COMMAND_SERVICES.get(n, set()), (n, own)
        assert PARAM_SERVICES - {'get_type_description'} <= own, (n, own)
        surface[n] = (sorted(subs), sorted(own - PARAM_SERVICES))
    print('command surface:', surface)

    # parameters are read-only: a set_parameters from the network is refused
    cli = g.create_client(SetParameters, '/pressure_node/set_parameters')
    wait_until(cli.service_is_ready, 20, 'pressure_node/set_parameters')
    req = SetParameters.Request(parameters=[Parameter(
        name='max_pressure_gauge_pa',
        value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1e6))])
    fut = cli.call_async(req)
    wait_until(fut.done, 20, 'the set_parameters answer')
    (res,) = fut.result().results
    assert not res.successful and 'read-only' in res.reason.lower(), res

    # out-of-range commands: refused (non-finite) or clamped; the pressure stays under the limit
    sp_pub = g.create_publisher(FluidPressure, '/pressure/setpoint', qos('/pressure/setpoint'))
    el_pub = g.create_publisher(PointStamped, '/elongation/setpoint',
                                qos('/elongation/setpoint'))
    wait_until(lambda: sp_pub.get_subscription_count() and el_pub.get_subscription_count(), 20,
               'the command topics to match')
    stop = threading.Event()

    def hammer():
        values = [1e9, math.inf, math.nan, P_ATM_PA + 5000.0, -1e9]
        k = 0
        while not stop.is_set():
            sp_pub.publish(FluidPressure(fluid_pressure=values[k % len(values)]))
            e = PointStamped()
            e.point.z = [10.0, math.nan, -5.0, math.inf][k % 4]
            el_pub.publish(e)
            k += 1
            time.sleep(0.005)
    t = threading.Thread(target=hammer, daemon=True)
    t.start()
    try:
        n0 = probe.count('/sim/pressure')
        wait_until(lambda: probe.count('/sim/pressure') > n0 + 1200, 60,
                   'six seconds of the plant under out-of-range commands')
    finally:
        stop.set()
        t.join(2)
    truth = [m.fluid_pressure - P_ATM_PA for m in probe.messages('/sim/pressure')]
    print(f'max gauge pressure under out-of-range commands: {max(truth):.1f} Pa '
          f'(limit {LIMIT_PA:g})')
    assert max(truth) < LIMIT_PA
    p.wait_for_output('/pressure/setpoint refused', 10)
    p.wait_for_output('/elongation/setpoint refused', 10)
    assert p.popen.poll() is None, '\n'.join(p.lines[-20:])
