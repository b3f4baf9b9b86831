"""Stopping a benchmark that runs the live sim graph: Ctrl-C ends it with status 130, and even a
SIGKILL of the bench leaves no node behind (its launcher dies with it: PR_SET_PDEATHSIG; without
it the graph would run on, orphaned, to the end of its --duration). The failure names the nodes
left."""
from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import psutil
import pytest
from conftest import wait_until
from helpers.reliability_model import sim_model

pytestmark = pytest.mark.graph


@pytest.fixture(scope='module')
def model_path(tmp_path_factory) -> Path:
    return sim_model(tmp_path_factory.mktemp('model'))


def _nodes(pid: int) -> dict[str, psutil.Process]:
    """node name (its ``__node:=`` argument) -> process, of the descendants of ``pid``."""
    out = {}
    for c in psutil.Process(pid).children(recursive=True):
        try:
            name = next((a.split(':=', 1)[1] for a in c.cmdline() if a.startswith('__node:=')),
                        None)
        except psutil.Error:
            continue
        if name is not None:
            out[name] = c
    return out


def _state(p: psutil.Process) -> str | None:
    """The process's state while it runs (None once it is gone or a zombie)."""
    try:
        st = p.status()
    except psutil.NoSuchProcess:
        return None
    return None if st == psutil.STATUS_ZOMBIE else st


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

    def left() -> dict[str, str]:
        return {name: st for name, n in nodes.items() if (st := _state(n)) is not None}
    wait_until(lambda: not left(), 20,
               lambda: f'every node the bench started to stop after its {sig.name}; left: '
               f'{left()}')
    assert 'Traceback' not in p.output
