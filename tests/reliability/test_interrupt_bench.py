"""Stopping a benchmark that runs the live sim graph: Ctrl-C ends it with status 130, and even a
SIGKILL of the bench leaves no node behind (its launcher dies with it: PR_SET_PDEATHSIG; without
it the graph would run on, orphaned, to the end of its --duration). The nodes are given the
launcher's longest shutdown to stop in, and the failure names those left."""
from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import psutil
import pytest
from conftest import wait_until
from helpers.reliability_model import sim_model

from inflasense_bringup.launcher import Timeouts

pytestmark = pytest.mark.graph


@pytest.fixture(scope='module')
def model_path(tmp_path_factory) -> Path:
    return sim_model(tmp_path_factory.mktemp('model'))


def _nodes(pid: int) -> list[psutil.Process]:
    out = []
    for c in psutil.Process(pid).children(recursive=True):
        try:
            if any(a.startswith('__node:=') for a in c.cmdline()):
                out.append(c)
        except psutil.Error:
            continue
    return out


#: the launcher's longest shutdown, when every step runs out (the SIGINT, SIGTERM and SIGKILL
#: waits of the nodes, then those of a recorder, stopped last; the bench's launch has none, so
#: this is an upper bound), and a margin for the load: late is allowed, left running is not
STOP_BUDGET_S = (2 * (Timeouts.sigterm_s + Timeouts.sigkill_s) + Timeouts.sigint_s
                 + Timeouts.sigint_last_s + 10.0)


def _describe(p: psutil.Process) -> str:
    try:
        name = next((a.split(':=', 1)[1] for a in p.cmdline() if a.startswith('__node:=')), '?')
        return f'{name} (pid {p.pid}, {p.status()})'
    except psutil.Error:
        return f'pid {p.pid}'


def _alive(p: psutil.Process) -> bool:
    try:
        return p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGKILL], ids=['SIGINT', 'SIGKILL'])
def test_a_stopped_bench_leaves_no_node_running(procs, model_path, sig):
    p = procs.cli('bench', '--only', 'sim_graph', '--sim-seconds', '120', '--settle-seconds',
                  '2', '--model', str(model_path))
    p.wait_for_output('0/120 s', 120)                 # settled: the graph is being measured
    nodes = wait_until(lambda: len(n := _nodes(p.popen.pid)) >= 8 and n, 10,
                       'the nodes of launch sim under the bench')
    p.signal(sig)
    try:
        status = p.popen.wait(45)
    except subprocess.TimeoutExpired:
        pytest.fail(f'bench did not stop within 45 s of {sig.name}:\n' + p.output[-1500:])
    assert status == (130 if sig == signal.SIGINT else -signal.SIGKILL), p.output[-1500:]
    wait_until(lambda: not any(_alive(n) for n in nodes), STOP_BUDGET_S,
               lambda: f'every node the bench started to stop after its {sig.name}; left: '
               + ', '.join(_describe(n) for n in nodes if _alive(n)))
    assert 'Traceback' not in p.output
