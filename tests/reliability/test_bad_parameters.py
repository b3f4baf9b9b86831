"""Parameters out of range, of the wrong type and NaN, at every node of the graph: the node exits
with status 2 (a configuration error: the launcher never respawns it) and one line naming the
parameter, never a traceback. All cases start at once (each is a process of its own)."""
from __future__ import annotations

import pytest
from conftest import wait_until

pytestmark = pytest.mark.graph

# (node module, bad parameter assignment, the name the error line must carry)
CASES = [
    ('inflasense_sim.node', 'tick_s:=0.5', 'tick_s'),
    ('inflasense_sim.node', 'scenario:=nosuch', 'scenario'),
    ('inflasense_camera.node', 'image_width:=-640', 'image_width'),
    ('inflasense_camera.node', 'encoding:=rgb16', 'encoding'),
    ('inflasense_features.node', 'S:=0', 'S'),
    ('inflasense_features.node', 'S:=nan', 'S'),
    ('inflasense_features.node', 'threads:=3', 'threads'),
    ('inflasense_estimator.node', "model_path:=''", 'model_path'),
    ('inflasense_estimator.node', 'model_path:=/no/such/model.npz', 'model.npz'),
    ('inflasense_tof.node', 'rate_hz:=-10.0', 'rate_hz'),
    ('inflasense_tof.node', 'backend:=nosuch', 'backend'),
    ('inflasense_mocap_bridge.node', 'base_origin_m:=[0.0, .nan]', 'base_origin_m'),
    ('inflasense_pressure.node', 'max_pressure_gauge_pa:=-5.0', 'max_pressure_gauge_pa'),
    ('inflasense_pressure.node', 'rate_hz:=1e9', 'rate_hz'),
    ('inflasense_elongation_ctrl.node', 'feedback:=nosuch', 'feedback'),
    ('inflasense_elongation_ctrl.node', 'rate_hz:=0.0', 'rate_hz'),
]


def test_bad_parameters_of_every_node_are_one_line_and_status_2(procs):
    started = [(procs.node(mod, '-p', assign, name=f'{mod} {assign}'), word)
               for mod, assign, word in CASES]
    wait_until(lambda: all(p.popen.poll() is not None for p, _ in started), 120,
               'every node to refuse its parameter')
    for p, word in started:
        p._t.join(2)
        lines = [ln for ln in p.lines if ln.strip()]
        assert p.popen.returncode == 2, (p.name, p.output[-2000:])
        assert 'Traceback' not in p.output, (p.name, p.output[-2000:])
        assert len(lines) == 1 and 'error' in lines[0] and word in lines[0], (p.name, lines)
