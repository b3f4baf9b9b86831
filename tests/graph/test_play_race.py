"""play against subscribers that already run: every message reaches every one of them, the
first and the last included, play after play (each play a new DDS participant, so a new race
between the player's discovery of the subscribers and theirs of the player).

Subscribers are real processes (``tests/helpers/count_sub.py``): reliable keep-last 100,
reliable keep-last 10, best-effort, and a transient-local one on a topic recorded so. The
plays run in one process (``tests/helpers/play_loop.py``), each with a context of its own, and
wait for a go between plays so that each play's messages are counted on their own.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ROOT, Proc, wait_until

from inflasense_bag.bagio import BagWriter, serialize

pytestmark = pytest.mark.graph

HELPERS = ROOT / 'tests' / 'helpers'
N_MAIN = 100     # /pl/main: 5 ms apart (0.5 s at -r 1)
N_TL = 10        # /pl/tl: recorded transient-local


def _qos(reliable: bool, depth: int, transient_local: bool = False):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def _write_bag(path: Path, storage: str) -> None:
    from std_msgs.msg import String
    with BagWriter(path, storage=storage) as w:
        w.add_topic('/pl/main', 'std_msgs/msg/String', [_qos(True, 10)])  # the usual keep-last 10
        w.add_topic('/pl/tl', 'std_msgs/msg/String', [_qos(True, 1, transient_local=True)])
        for i in range(N_MAIN):
            w.write('/pl/main', 1_000_000_000 + i * 5_000_000, serialize(String(data=str(i))))
        for i in range(N_TL):
            w.write('/pl/tl', 1_000_000_000 + i * 50_000_000 + 1, serialize(String(data=str(i))))


#: subscribers whose history holds a whole play: complete at any rate. A keep-last 10 reader
#: that falls 10 messages behind (a 10 ms stall at -r 20 here) loses in its own history, what
#: ever the publisher does; at -r 1 (200 Hz) it must get every message.
FIT_ANY_RATE = ('reliable100', 'latched')


def _must_complete(q: str, rate: float) -> bool:
    """Subscriber ``q`` gets every message of a play at ``rate``."""
    return q != 'besteffort' and (rate <= 1.0 or q in FIT_ANY_RATE)


SUBS = [('/pl/main', 'reliable100'), ('/pl/main', 'keeplast10'), ('/pl/main', 'besteffort'),
        ('/pl/tl', 'latched')]


class _Loop:
    """play_loop.py with its stdin, stepped one play at a time."""

    def __init__(self, argv: list[str]) -> None:
        self.p = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
        self.lines: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip('\n'))

    def played(self, i: int, timeout: float) -> str:
        def line():
            if self.p.poll() is not None and not any(
                    ln.startswith(f'PLAYED {i} ') for ln in self.lines):
                pytest.fail('play_loop exited:\n' + '\n'.join(self.lines[-40:]))
            return next((ln for ln in self.lines if ln.startswith(f'PLAYED {i} ')), None)
        return wait_until(line, timeout, f'play {i}')

    def go(self) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write('\n')
        self.p.stdin.flush()

    def close(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait(5)


def _received(proc: Proc) -> list[str]:
    return [ln[2:] for ln in list(proc.lines) if ln.startswith('m ')]


def _run_plays(tmp_path: Path, storage: str, plays: int, rate_cycle: tuple[float, ...],
               wait_subscribers: int, topics: tuple[str, ...]) -> dict[str, list[int]]:
    bag = tmp_path / f'bag_{storage}'
    if not bag.exists():
        _write_bag(bag, storage)
    subs = {q: Proc([sys.executable, str(HELPERS / 'count_sub.py'), '--topic', t, '--qos', q],
                    f'sub {q}') for t, q in SUBS if t in topics}
    loops: list[_Loop] = []
    lost: dict[str, list[int]] = {q: [] for q in subs}
    complete: dict[str, list[bool]] = {q: [] for q in subs}
    try:
        for s in subs.values():
            s.wait_for_output('READY', 30)
        seen = {q: 0 for q in subs}
        expected = {q: [str(i) for i in range(N_TL if q == 'latched' else N_MAIN)] for q in subs}
        i = 0
        for rate in rate_cycle:
            n = plays // len(rate_cycle)
            argv = [sys.executable, str(HELPERS / 'play_loop.py'), str(bag), '--plays', str(n),
                    '--rate', str(rate), '--step', '--topics', *topics]
            if wait_subscribers:
                argv += ['--wait-subscribers', str(wait_subscribers)]
            loop = _Loop(argv)
            loops.append(loop)
            for k in range(n):
                line = loop.played(k, 60)
                # reliable: play returned after every reader acknowledged; the callbacks follow
                # (waited for where the whole play must arrive: a reader that may lose some
                # would hold every play up to the deadline)
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline and any(
                        len(_received(s)) - seen[q] < len(expected[q])
                        for q, s in subs.items() if _must_complete(q, rate)):
                    time.sleep(0.02)
                time.sleep(0.1)
                for q, s in subs.items():
                    got = _received(s)[seen[q]:]
                    seen[q] += len(got)
                    if q == 'besteffort':   # as the transport allows: in order, no repeats
                        assert got == sorted(got, key=int) and len(set(got)) == len(got), got
                    else:   # reliable: in order, none twice
                        assert got == sorted(got, key=int) and len(set(got)) == len(got), got
                    lost[q].append(len(expected[q]) - len(got))
                    if _must_complete(q, rate):
                        complete[q].append(got == expected[q])
                print(f'{storage} -r {rate} play {i}: {line} lost {[lost[q][-1] for q in subs]}')
                i += 1
                loop.go()
    finally:
        for lp in loops:
            lp.close()
        for s in subs.values():
            s.stop()
    return lost, complete


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_play_reaches_running_subscribers_every_time(tmp_path, storage):
    """8 plays (4 at -r 1, 4 at -r 20) that wait for the three subscribers of /pl/main."""
    lost, complete = _run_plays(tmp_path, storage, 8, (1.0, 20.0), 3, ('/pl/main',))
    print(storage, 'messages lost per subscriber:', {q: sum(v) for q, v in lost.items()})
    for q in ('reliable100', 'keeplast10'):
        assert complete[q] and all(complete[q]), (q, lost[q])


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_play_without_wait_subscribers_finds_them_all(tmp_path, storage):
    """Plays that are told nothing of the subscribers, on both topics (one transient-local)."""
    lost, complete = _run_plays(tmp_path, storage, 4, (1.0, 20.0), 0, ('/pl/main', '/pl/tl'))
    print(storage, 'messages lost per subscriber:', {q: sum(v) for q, v in lost.items()})
    for q in ('reliable100', 'keeplast10', 'latched'):
        assert complete[q] and all(complete[q]), (q, lost[q])
