"""Test harness shared by every test: a ROS domain of this run's own, localhost discovery,
node processes started for real, and waits on conditions with deadlines (never bare sleeps)."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: real rosbag2 recordings (see fixtures/rosbag2/README.md)
FIXTURES = ROOT / 'tests' / 'fixtures' / 'rosbag2'


def _test_domain() -> int:
    """This process's ROS_DOMAIN_ID: the run's base (``INFLASENSE_TEST_DOMAIN``, else drawn
    at random in 10-89) plus the pytest-xdist worker's number (gw0 0, gw1 1, ...).

    The controlling process draws the base and leaves it in the environment, which its workers
    inherit: the workers of one run never share a domain, and neither do two runs (but by the
    draw).
    """
    base = os.environ.get('INFLASENSE_TEST_DOMAIN')
    if base is None:
        base = str(random.Random(os.getpid() ^ time.time_ns()).randint(10, 89))
        os.environ['INFLASENSE_TEST_DOMAIN'] = base
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    return int(base) + int(worker.removeprefix('gw') or 0)


# Every test run gets its own ROS_DOMAIN_ID (parallel runs must not cross-talk, nor the workers
# of one run) and DDS discovery stays on localhost. Set before rclpy is imported anywhere.
os.environ['ROS_DOMAIN_ID'] = str(_test_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('PYTHONUNBUFFERED', '1')


def wait_until(pred: Callable[[], Any], timeout: float,
               what: str | Callable[[], str] = 'condition', poll: float = 0.02) -> Any:
    """Poll ``pred`` until truthy or ``timeout`` (s) passes; then fail naming ``what``.

    ``what`` may be a callable: it is called at the failure, so that a message quoting live
    state (a node's output, the last /diagnostics) shows that state at the deadline, not at
    the start of the wait.
    """
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            try:
                text = what() if callable(what) else what
            except Exception as exc:   # the timeout is the failure, not the message's
                text = f'(its message failed: {exc!r})'
            pytest.fail(f'timed out after {timeout:.1f} s waiting for {text}')
        time.sleep(poll)


class Proc:
    """A child process (a node, a verb) with its output collected in the background."""

    def __init__(self, argv: Sequence[str], name: str, env: dict[str, str] | None = None,
                 cwd: str | Path | None = None,
                 preexec_fn: Callable[[], None] | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.lines: list[str] = []
        self.started_at = time.monotonic()
        self.popen = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env or dict(os.environ), cwd=cwd, start_new_session=True, preexec_fn=preexec_fn)
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip('\n'))

    @property
    def output(self) -> str:
        return '\n'.join(self.lines)

    def wait_for_output(self, text: str, timeout: float) -> None:
        wait_until(lambda: any(text in ln for ln in self.lines), timeout,
                   lambda: f'{self.name} to print {text!r}; got:\n{self.output[-2000:]}')

    def signal(self, sig: int = signal.SIGINT) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGTERM and SIGKILL of the whole process group after ``timeout``."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                for sig in (signal.SIGTERM, signal.SIGKILL):
                    try:
                        os.killpg(self.popen.pid, sig)
                    except ProcessLookupError:
                        break
                    try:
                        self.popen.wait(3)
                        break
                    except subprocess.TimeoutExpired:
                        continue
        self._t.join(2)
        return self.popen.returncode

    def ended_cleanly(self) -> bool:
        """Whether it exited cleanly: status 0, or status and report of ``run_node``'s teardown
        watchdog (the node had stopped and closed; the middleware's teardown overran)."""
        from inflasense_common.node_main import TeardownReport
        rc = self.popen.poll()
        if rc == 0:
            return True
        self._t.join(2)     # its output to the end
        report = TeardownReport()
        for line in self.lines:
            report.feed(line)
        return report.cut_short(rc)


@pytest.fixture
def procs():
    """Start processes with ``procs.start(argv, name)``; all are stopped after the test."""
    started: list[Proc] = []

    class Starter:
        @staticmethod
        def start(argv: Sequence[str], name: str | None = None, **kw: Any) -> Proc:
            p = Proc(argv, name or Path(argv[0]).name, **kw)
            started.append(p)
            return p

        @staticmethod
        def node(module: str, *ros_args: str, name: str | None = None, **kw: Any) -> Proc:
            """``python -m module --ros-args ...`` (a node's main)."""
            argv = [sys.executable, '-m', module]
            if ros_args:
                argv += ['--ros-args', *ros_args]
            return Starter.start(argv, name or module.split('.')[0], **kw)

        @staticmethod
        def cli(*args: str, **kw: Any) -> Proc:
            return Starter.start([sys.executable, '-m', 'inflasense_bringup.cli', *args],
                                 'inflasense ' + (args[0] if args else ''), **kw)

    yield Starter
    for p in reversed(started):
        p.stop()


def run_cli(*args: str, timeout: float = 300, **kw: Any) -> subprocess.CompletedProcess[str]:
    """Run an ``inflasense`` verb to completion; returns the completed process."""
    return subprocess.run([sys.executable, '-m', 'inflasense_bringup.cli', *args],
                          capture_output=True, text=True, timeout=timeout, **kw)


class Probe:
    """An in-test rclpy node that subscribes to topics and keeps what arrives."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f'probe_{os.getpid()}_{id(self) % 100000}',
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[tuple[float, Any]]] = {}
        self._lock = threading.Lock()
        self._t = threading.Thread(target=self._spin, daemon=True)
        self._t.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                break

    def subscribe(self, topic: str, msg_cls: Any, qos: Any = 10, raw: bool = False) -> list:
        self.received[topic] = []
        buf = self.received[topic]

        def cb(msg: Any) -> None:
            with self._lock:
                buf.append((time.monotonic(), msg))
        self.node.create_subscription(msg_cls, topic, cb, qos, raw=raw)
        return buf

    def messages(self, topic: str) -> list[Any]:
        with self._lock:
            return [m for _, m in self.received.get(topic, [])]

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self.received.get(topic, []))

    def rate(self, topic: str, window_s: float = 2.0) -> float:
        with self._lock:
            ts = [t for t, _ in self.received.get(topic, [])]
        now = time.monotonic()
        ts = [t for t in ts if now - t <= window_s]
        if len(ts) < 2:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        self._t.join(2)


@pytest.fixture
def probe():
    p = Probe()
    yield p
    p.close()
