"""The repository as a colcon workspace's source: build (plain and --symlink-install), launch
from the install space with the sources moved away, and `colcon test`.

`colcon test` runs every package's tests but the simulator's (``--packages-skip
inflasense_sim``): those are minutes of simulated physics that the main pytest run already
takes from the sources, and the simulator itself runs from the install space in the launches
below.

Every command runs in a clean environment that has only the venv's tools on PATH and the
sourced ``install/setup.bash``, from a directory outside the workspace, as a ROS user would.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

pytestmark = [pytest.mark.graph, pytest.mark.slow]
BIN = Path(sys.executable).parent


def _copy_sources(dest: Path) -> None:
    """The repository's files (tracked and new, not ignored) under ``dest``."""
    files = subprocess.run(['git', 'ls-files', '-z', '--cached', '--others', '--exclude-standard'],
                           cwd=ROOT, capture_output=True, check=True).stdout.split(b'\0')
    for name in filter(None, files):
        src = ROOT / name.decode()
        if src.is_file():
            target = dest / name.decode()
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


def _shell(script: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = {'HOME': os.environ.get('HOME', '/root'), 'PATH': f'{BIN}:/usr/bin:/bin',
           'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID'],
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
    return subprocess.run(['bash', '-c', 'set -e\n' + script], cwd=cwd, env=env, text=True,
                          capture_output=True, timeout=timeout)


def _build(ws: Path, *flags: str) -> None:
    _copy_sources(ws / 'src' / 'inflasense')
    r = _shell(f'colcon build {" ".join(flags)} --event-handlers console_direct-', ws)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert (ws / 'install' / 'setup.bash').is_file()


def test_plain_install_launches_and_tests_without_the_sources(tmp_path):
    ws = tmp_path / 'ws'
    _build(ws)
    share = ws / 'install' / 'inflasense_bringup' / 'share' / 'inflasense_bringup' / 'config'
    assert {p.name for p in share.glob('*.yaml')} >= {'sim.yaml', 'sim-collect.yaml',
                                                      'hardware.yaml'}
    r = _shell('colcon test --packages-skip inflasense_sim --event-handlers console_direct- '
               '>/dev/null\n'
               'colcon test-result --all', ws)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    summary = r.stdout.strip().splitlines()[-1]
    assert summary.startswith('Summary: ') and ' 0 errors, 0 failures' in summary, summary
    assert int(summary.split()[1]) > 0, summary

    shutil.move(str(ws / 'src'), str(tmp_path / 'moved_away'))
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    r = _shell(f'source {ws}/install/setup.bash\n'
               'python3 -c "import inflasense_sim; print(inflasense_sim.__file__)"\n'
               'inflasense launch sim --print\n'
               'inflasense launch sim-collect --duration 8', elsewhere, timeout=180)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert str(ws / 'install' / 'inflasense_sim') in r.stdout.splitlines()[0]
    assert f'params file: {share / "sim.yaml"}' in out
    assert f'params {share / "sim-collect.yaml"}' in out
    assert 'every process stopped cleanly' in out


def test_symlink_install_launches_with_the_package_config(tmp_path):
    ws = tmp_path / 'ws'
    _build(ws, '--symlink-install')
    r = _shell(f'source {ws}/install/setup.bash\n'
               'inflasense launch sim-collect --duration 8', tmp_path, timeout=180)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    config = ws / 'src' / 'inflasense' / 'src' / 'inflasense_bringup' / 'config'
    assert f'params {config / "sim-collect.yaml"}' in out
    assert 'every process stopped cleanly' in out
