"""Every node of the sim graph stopped by SIGINT or SIGTERM at random moments (start-up,
steady state, under load, and a second signal soon after the first): exit status 0 (or the
report and status of run_node's teardown watchdog after a clean stop), no traceback, and
pressure_node's last duty is the safe one every time.

The nodes are started as the launcher starts them (``profiles.node_specs`` of the ``sim``
profile, with SIGINT/SIGTERM held blocked across exec until run_node takes them), all eight at
once on 2 cores, which is the load; rounds run one after another.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import Proc, wait_until

from inflasense_bringup.profiles import (
    default_params_path,
    get_profile,
    load_params_file,
    node_specs,
    parse_override,
)
from inflasense_common.process import hold_stop_signals_preexec
from inflasense_common.ros_env import node_env

pytestmark = pytest.mark.graph

#: rounds per run; each run draws new moments (INFLASENSE_STOP_ROUNDS=50 for a longer soak)
ROUNDS = int(os.environ.get('INFLASENSE_STOP_ROUNDS', '10'))
SAFE = (0.0, 1.0)


@pytest.fixture(scope='module')
def model_file(tmp_path_factory):
    from inflasense_estimator.model import fit_model
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 6 * 3 * 3))   # grid 3: 6 S^2 features
    path = tmp_path_factory.mktemp('model') / 'm.npz'
    return fit_model(X, rng.normal(size=(60, 3)) * 10.0, 3).save(path)


def _plan(rng: random.Random) -> tuple[str, float]:
    """(phase, delay after start in s): start-up, steady state, later under the whole load."""
    phase = rng.choice(('start-up', 'start-up', 'steady', 'load'))
    if phase == 'start-up':
        return phase, rng.uniform(0.0, 2.5)
    if phase == 'steady':
        return phase, rng.uniform(2.5, 6.0)
    return phase, rng.uniform(6.0, 9.0)


def test_every_node_stops_cleanly_on_signals_at_random_moments(probe, model_file):
    from std_msgs.msg import Float32MultiArray
    probe.subscribe('/valves/duty', Float32MultiArray, qos=100)
    profile = get_profile('sim')
    params = load_params_file(default_params_path(profile))
    specs = node_specs(profile, params,
                       [parse_override(f'estimator_node.model_path:={model_file}')],
                       env=node_env())
    assert {s.name for s in specs} >= {'camera_node', 'features_node', 'estimator_node',
                                       'tof_node', 'mocap_node', 'pressure_node',
                                       'elongation_ctrl_node', 'sim_node'}, [s.name for s in specs]
    assert all(s.hold_signals for s in specs), [s.name for s in specs if not s.hold_signals]
    rng = random.Random(int(os.environ.get('INFLASENSE_STOP_SEED', str(time.time_ns()))))
    sent = {signal.SIGINT: 0, signal.SIGTERM: 0}
    phases: dict[str, int] = {}
    codes: dict[int, int] = {}
    bad: list[str] = []
    pressure_checked = 0
    for rnd in range(ROUNDS):
        with probe._lock:
            probe.received['/valves/duty'].clear()
        nodes = [Proc(s.argv, s.name, env=dict(s.env or os.environ),
                      preexec_fn=hold_stop_signals_preexec if s.hold_signals else None)
                 for s in specs]
        plans = {n.name: _plan(rng) for n in nodes}
        events = []
        for n in nodes:
            phase, delay = plans[n.name]
            phases[phase] = phases.get(phase, 0) + 1
            first = rng.choice((signal.SIGINT, signal.SIGTERM))
            events.append((n.started_at + delay, n, first))
            if rng.random() < 0.5:   # a second signal while the first is being handled
                events.append((n.started_at + delay + rng.uniform(0.0, 0.3), n,
                               rng.choice((signal.SIGINT, signal.SIGTERM))))
        for when, n, sig in sorted(events, key=lambda e: e[0]):
            time.sleep(max(0.0, when - time.monotonic()))
            if n.popen.poll() is None:
                n.popen.send_signal(sig)
                sent[sig] += 1
        for n in nodes:
            try:
                n.popen.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(n.popen.pid, signal.SIGKILL)
                n.popen.wait(5)
            n._t.join(2)
            codes[n.popen.returncode] = codes.get(n.popen.returncode, 0) + 1
            if not n.ended_cleanly() or 'Traceback' in n.output:
                bad.append(f'round {rnd} {n.name} ({plans[n.name][0]}, '
                           f'{plans[n.name][1]:.2f} s): exit {n.popen.returncode}\n'
                           f'{n.output[-1500:]}')
        # pressure_node's last duty: the safe one (none at all if stopped before its first)
        wait_until(lambda: not probe.received['/valves/duty'] or
                   time.monotonic() - probe.received['/valves/duty'][-1][0] > 0.3, 5,
                   'the duty stream to end')
        duties = [tuple(m.data) for m in probe.messages('/valves/duty')]
        if duties:
            pressure_checked += 1
            if duties[-1] != SAFE:
                bad.append(f'round {rnd}: pressure_node last duty {duties[-1]} '
                           f'({plans["pressure_node"]})')
    print(f'signals sent: SIGINT {sent[signal.SIGINT]}, SIGTERM {sent[signal.SIGTERM]}; '
          f'first-signal phases {phases}; exit codes {codes}; '
          f'pressure_node duty streams checked {pressure_checked}; failures {len(bad)}')
    assert not bad, '\n\n'.join(bad[:5])
