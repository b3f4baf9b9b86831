"""``inflasense launch`` end to end with stand-in nodes that need no ROS (tests/helpers)."""
from __future__ import annotations

import os
import re
import signal
from pathlib import Path

import psutil
import pytest
from conftest import ROOT, run_cli, wait_until

from inflasense_bringup.profiles import PROFILES

HELPERS = ROOT / 'tests' / 'helpers'


@pytest.fixture
def env():
    e = dict(os.environ)
    e['PYTHONPATH'] = os.pathsep.join(p for p in (str(HELPERS), e.get('PYTHONPATH')) if p)
    return e


def profile(tmp_path: Path, nodes: str, params: str) -> Path:
    (tmp_path / 'params.yaml').write_text(params)
    path = tmp_path / 'profile.yaml'
    path.write_text('description: stand-ins\nparams: params.yaml\nnodes:\n' + nodes)
    return path


TWO = ('  - {name: alpha, module: launch_sleeper}\n'
       '  - {name: beta, module: launch_sleeper, respawn: true, respawn_delay_s: 0.2}\n')
PARAMS = ('/**:\n  ros__parameters:\n    shared: 1\n'
          'alpha:\n  ros__parameters:\n    colour: red\n'
          'beta:\n  ros__parameters: {}\n')


def pids_started(output: str) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for name, pid in re.findall(r'\[launch\] (?:started|respawned) (\S+) \(pid (\d+)\)', output):
        out.setdefault(name, []).append(int(pid))
    return out


def gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_duration_runs_every_node_with_its_params_then_exits_0(tmp_path, env):
    prof = profile(tmp_path, TWO, PARAMS + 'gamma:\n  ros__parameters: {colour: green}\n')
    r = run_cli('launch', '--profile-file', str(prof), '--duration', '3',
                '-p', 'beta.colour:=blue', '-p', 'alpha.shared:=2', env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    alpha = next(ln for ln in out if ln.startswith('[alpha] alpha ready'))
    beta = next(ln for ln in out if ln.startswith('[beta] beta ready'))
    assert alpha.endswith('params {"colour": "red", "shared": 2}')
    assert beta.endswith('params {"colour": "blue", "shared": 1}')
    assert '[launch] done (duration of 3 s reached): every process stopped cleanly' in \
        r.stderr.splitlines()
    assert (f"[launch] warning: {tmp_path / 'params.yaml'} has a section 'gamma', which is no "
            'node of profile profile') in r.stderr.splitlines()


def test_a_crashing_node_makes_the_exit_status_non_zero_and_is_named(tmp_path, env):
    prof = profile(tmp_path, TWO, PARAMS + 'alpha:\n  ros__parameters:\n'
                   '    exit_after_s: 0.3\n    exit_code: 3\n')
    r = run_cli('launch', '--profile-file', str(prof), '--duration', '30', env=env, timeout=60)
    assert r.returncode == 1
    assert r.stderr.splitlines()[-1] == ('inflasense launch: error: alpha exited with status 3'
                                         ' (its last line: alpha exits with 3)')
    assert '[alpha] alpha exits with 3' in r.stderr
    assert '[launch] shutting down (alpha failed)' in r.stderr  # at once: fail fast


def test_keep_going_leaves_the_others_running_and_still_reports(tmp_path, env):
    prof = profile(tmp_path, TWO, PARAMS + 'alpha:\n  ros__parameters:\n'
                   '    exit_after_s: 0.2\n    exit_code: 5\n')
    r = run_cli('launch', '--profile-file', str(prof), '--duration', '2', '--keep-going',
                env=env, timeout=60)
    assert r.returncode == 1
    assert 'reached' in r.stderr and 'alpha exited with status 5' in r.stderr.splitlines()[-1]


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_a_signalled_launcher_stops_its_nodes_and_leaves_none(tmp_path, env, procs, sig):
    prof = profile(tmp_path, TWO, PARAMS)
    p = procs.cli('launch', '--profile-file', str(prof), env=env)
    p.wait_for_output('[alpha] alpha ready', 30)
    p.wait_for_output('[beta] beta ready', 30)
    pids = pids_started(p.output)
    p.signal(sig)
    assert p.popen.wait(30) == 0, p.output
    assert f'received {signal.Signals(sig).name}' in p.output
    # Either way the nodes get SIGINT first (their handler runs), as ros2 launch does.
    assert '[alpha] alpha stopping' in p.lines and '[beta] beta stopping' in p.lines
    for pid in pids['alpha'] + pids['beta']:
        wait_until(lambda pid=pid: gone(pid), 10, f'node pid {pid} to be gone')


def test_a_missing_module_is_reported_and_nothing_starts(tmp_path, env):
    prof = profile(tmp_path, TWO + '  - {name: ghost, module: no_such_node_module}\n', PARAMS)
    r = run_cli('launch', '--profile-file', str(prof), '--print', env=env)
    assert 'ghost (no respawn; cannot start: module no_such_node_module not found):' in \
        r.stdout.splitlines()
    assert 'alpha (no respawn):' in r.stdout.splitlines()
    r = run_cli('launch', '--profile-file', str(prof), '--duration', '5', env=env, timeout=60)
    assert r.returncode == 1
    assert '[launch] ghost failed to start: module no_such_node_module not found' in r.stderr
    assert r.stderr.splitlines()[-1] == (
        'inflasense launch: error: nodes cannot start (ghost: module no_such_node_module not '
        'found); nothing started')
    assert 'ready' not in r.stdout


def test_keep_going_starts_the_others_despite_a_missing_module(tmp_path, env):
    prof = profile(tmp_path, TWO + '  - {name: ghost, module: no_such_node_module}\n', PARAMS)
    r = run_cli('launch', '--profile-file', str(prof), '--duration', '2.5', '--keep-going',
                env=env, timeout=60)
    assert r.returncode == 1
    assert '[alpha] alpha ready' in r.stdout and '[beta] beta ready' in r.stdout
    assert r.stderr.splitlines()[-1] == ('inflasense launch: error: ghost failed to start '
                                         '(module no_such_node_module not found)')


def one_line_error(r) -> str:
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith('inflasense launch: error: ')
    return lines[0]


def test_bad_input_gives_one_line_errors(tmp_path):
    assert "unknown profile 'nope' (expected one of: sim, sim-collect, hardware)" in \
        one_line_error(run_cli('launch', 'nope'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('camera_node:\n  ros__parameters:\n    backend: [sim\n')
    assert f'{bad}: invalid YAML at line 4' in one_line_error(
        run_cli('launch', 'sim', '--config', str(bad)))
    flat = tmp_path / 'flat.yaml'
    flat.write_text('backend: sim\n')
    assert f"{flat}: line 1: section 'backend' is not in the form" in one_line_error(
        run_cli('launch', 'sim', '--config', str(flat)))
    assert f'params file {tmp_path}/none.yaml does not exist' in one_line_error(
        run_cli('launch', 'sim', '--config', str(tmp_path / 'none.yaml')))
    (tmp_path / 'bag').mkdir()
    assert 'exists already, not overwriting' in one_line_error(run_cli(
        'launch', 'sim-collect', '--record', str(tmp_path / 'bag'), '--print'))
    assert 'which profile?' in one_line_error(run_cli('launch'))
    assert '--images only applies to --record' in one_line_error(
        run_cli('launch', 'sim-collect', '--images'))
    assert 'not of the form NODE.PARAM:=VALUE' in one_line_error(
        run_cli('launch', 'sim-collect', '-p', 'backend:=sim', '--print'))
    assert 'estimator_node needs parameter model_path' in one_line_error(
        run_cli('launch', 'sim', '-p', "estimator_node.model_path:=''", '--print'))
    skip_all = [a for n in PROFILES['sim-collect'].nodes for a in ('--skip', n.name)]
    assert 'nothing to launch' in one_line_error(run_cli('launch', 'sim-collect', *skip_all))


def test_list_shows_every_profile_and_its_nodes():
    r = run_cli('launch', '--list')
    assert r.returncode == 0, r.stderr
    for profile in PROFILES.values():
        assert f'{profile.name}: {profile.description}' in r.stdout
        for node in profile.nodes:
            assert re.search(rf'^  {node.name} +{re.escape(node.module)} ', r.stdout, re.M)


def test_print_shows_the_exact_command_of_each_node(tmp_path):
    bag = tmp_path / 'out'
    r = run_cli('launch', 'sim', '--print', '-p', 'estimator_node.model_path:=m.npz',
                '--record', str(bag), '--images')
    assert r.returncode == 0, r.stderr
    params = ROOT / 'src' / 'inflasense_bringup' / 'config' / 'sim.yaml'
    assert f'params file: {params}' in r.stdout
    # in lockstep: on sim time, the user's -p last (it wins)
    assert (f'-m inflasense_estimator.node --ros-args -r __node:=estimator_node --params-file '
            f'{params} -p estimator_node:use_sim_time:=true '
            f'-p estimator_node:model_path:=m.npz') in r.stdout
    assert re.search(rf'record \(started first, stopped last\):\n  \S+ -m inflasense_bringup'
                     rf'\.cli record -o {bag} --use-sim-time --lockstep recorder /features '
                     rf'.*/camera/image_raw', r.stdout)
    assert not bag.exists()


def test_a_sim_profile_runs_in_lockstep_unless_asked_for_real_time():
    lockstep = run_cli('launch', 'sim', '--print', '--duration', '20',
                       '-p', 'estimator_node.model_path:=m.npz')
    assert lockstep.returncode == 0, lockstep.stderr
    sim = re.search(r'^sim_node .*\n  (.*)$', lockstep.stdout, re.M).group(1)
    assert '-p sim_node:lockstep:=true' in sim
    assert '-p sim_node:duration_s:=20.0' in sim
    participants = re.search(r"lockstep_participants:=\[(.*?)\]", sim).group(1).split(', ')
    assert 'recorder' not in participants      # no --record
    assert participants == ['camera_node', 'features_node', 'estimator_node', 'tof_node',
                            'mocap_node', 'pressure_node', 'elongation_ctrl_node',
                            'setpoint_sequence']
    for name in participants:
        assert f'-p {name}:use_sim_time:=true' in lockstep.stdout
    skipped = run_cli('launch', 'sim', '--print', '--skip', 'tof_node',
                      '-p', 'estimator_node.model_path:=m.npz')
    assert 'tof_node' not in re.search(r'lockstep_participants:=\[(.*?)\]',
                                       skipped.stdout).group(1)
    real = run_cli('launch', 'sim', '--print', '--realtime', '--duration', '20',
                   '-p', 'estimator_node.model_path:=m.npz')
    assert real.returncode == 0, real.stderr
    assert '-p sim_node:lockstep:=false' in real.stdout
    assert 'use_sim_time' not in real.stdout and 'duration_s' not in real.stdout
    hw = run_cli('launch', 'hardware', '--print', '--skip', 'estimator_node')
    assert hw.returncode == 0, hw.stderr
    assert 'use_sim_time' not in hw.stdout and 'lockstep' not in hw.stdout
    refused = run_cli('launch', 'hardware', '--realtime', '--print', '--skip', 'estimator_node')
    assert refused.returncode != 0 and '--realtime applies to the sim profiles' in \
        refused.stderr
