"""setpoint_sequence: publish a series of elongation steps on /elongation/setpoint.

Default: the paper's Fig. 7 kind of series, steps between 30 and 80 mm including 50 mm, held
``hold_s`` each [A: the figure holds each step ~8-10 s]. The sequence comes from parameters
(``z_m`` with ``hold_s``, or explicit ``times_s``) or a YAML file (``file``)::

    # each row: [start time (s) from the node's start, z (m)]
    steps:
      - [0.0, 0.040]
      - [8.0, 0.060]

As a one-shot command: ``setpoint_sequence --z-mm 50`` publishes one setpoint and exits.
The current setpoint is republished at ``republish_hz`` so that a controller started late
still gets it (the topic is volatile).

With ``use_sim_time`` (a lockstep simulation) the series runs in sim time: it starts
``start_delay_s`` after the stamp of the first feedback message (or at sim time 0), each step
publishes the setpoint in force one tick (20 ms) ahead, stamped with the instant it takes effect,
and reports on /sim/lockstep, so the controller has it when that instant comes.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from inflasense_common.contract import FRAME_BASE, qos
from inflasense_common.errors import ConfigError
from inflasense_common.lockstep import LockstepReporter, StepClock, StepGrid
from inflasense_common.node_main import run_node
from inflasense_common.params import declare_config
from inflasense_common.stamps import fill_stamp, to_ns

#: the period of the series' timer (s); on sim time also how far ahead a setpoint goes out
TICK_S = 0.02

#: Step series of the paper's Fig. 7 kind (mm) [A: values chosen within its ~30-80 mm range]
PAPER_STEPS_MM = (40.0, 60.0, 50.0, 70.0, 30.0, 80.0, 50.0)


def build_sequence(z_m: Sequence[float], hold_s: float,
                   times_s: Sequence[float] = ()) -> list[tuple[float, float]]:
    """[(start time s, z m)] from setpoint values and either a hold time or explicit times.

    Raises:
        ConfigError: mismatched lengths, non-increasing times, non-finite or negative values.
    """
    if not z_m:
        raise ConfigError('parameter \'z_m\' must hold at least one setpoint')
    if times_s:
        if len(times_s) != len(z_m):
            raise ConfigError(f'parameter \'times_s\' must have {len(z_m)} values like z_m, '
                              f'got {len(times_s)}')
        times = [float(t) for t in times_s]
    else:
        if not hold_s > 0:
            raise ConfigError(f'parameter \'hold_s\' must be > 0, got {hold_s!r}')
        times = [i * float(hold_s) for i in range(len(z_m))]
    seq = [(t, float(z)) for t, z in zip(times, z_m, strict=True)]
    check_sequence(seq)
    return seq


def check_sequence(seq: Sequence[tuple[float, float]]) -> None:
    """Raise ConfigError unless times increase from >= 0 and every z is finite and >= 0."""
    prev = -math.inf
    for t, z in seq:
        if not (math.isfinite(t) and math.isfinite(z)) or z < 0 or t < 0:
            raise ConfigError(f'setpoint sequence: bad step ({t!r} s, {z!r} m)')
        if t <= prev:
            raise ConfigError(f'setpoint sequence: times must increase, got {t} after {prev}')
        prev = t


def load_sequence_file(path: str | Path) -> list[tuple[float, float]]:
    """Read ``steps: [[t_s, z_m], ...]`` from a YAML file.

    Raises:
        ConfigError: the file does not have that shape.
    """
    import yaml
    data = yaml.safe_load(Path(path).read_text())
    rows = data.get('steps') if isinstance(data, dict) else data
    try:
        seq = [(float(r[0]), float(r[1])) for r in rows]
    except (TypeError, ValueError, IndexError, KeyError):
        raise ConfigError(f'{path}: expected "steps: [[t_s, z_m], ...]"') from None
    check_sequence(seq)
    return seq


def setpoint_at(seq: Sequence[tuple[float, float]], t_s: float,
                loop: bool = False, hold_s: float = 0.0) -> tuple[int, float] | None:
    """(index, z) of the step in force at ``t_s`` s after the start; None before the first.

    With ``loop`` the series repeats with period last start + ``hold_s``.
    """
    if loop and seq:
        period = seq[-1][0] + hold_s
        if period > 0:
            t_s = math.fmod(t_s, period)
    idx = None
    for i, (t, _) in enumerate(seq):
        if t <= t_s:
            idx = i
        else:
            break
    return None if idx is None else (idx, seq[idx][1])


@dataclass(frozen=True)
class SequenceConfig:
    """Parameters of the setpoint_sequence node."""

    z_m: tuple[float, ...] = field(default=tuple(v / 1000 for v in PAPER_STEPS_MM), metadata={
        'description': 'elongation setpoints (m)'})
    hold_s: float = field(default=8.0, metadata={'description': 'hold time of each step (s)'})
    times_s: tuple[float, ...] = field(default=(), metadata={
        'description': 'explicit start times (s) of the steps (overrides hold_s)'})
    file: str = field(default='', metadata={
        'description': 'YAML file with steps: [[t_s, z_m], ...] (overrides z_m)'})
    loop: bool = field(default=False, metadata={'description': 'repeat the series'})
    republish_hz: float = field(default=2.0, metadata={
        'description': 'republish the current setpoint at this rate (0: on change only)'})
    exit_when_done: bool = field(default=False, metadata={
        'description': 'exit hold_s after the last step starts'})
    once_z_m: float = field(default=math.nan, metadata={
        'description': 'one-shot: publish this z (m) once and exit'})
    wait_subscribers: int = field(default=1, metadata={
        'description': 'start the clock of the series once this many subscribers matched '
                       '(the topic is volatile: what goes out before is lost)'})
    wait_timeout_s: float = field(default=10.0, metadata={
        'description': 'start anyway after this long (s)'})
    wait_for_feedback: str = field(default='', metadata={
        'description': "'' | camera | mocap | tof: also wait for the first message of that "
                       'feedback topic before starting (the camera pipeline comes up slowly)'})
    start_delay_s: float = field(default=0.0, metadata={
        'description': 'then wait this long before the first step (s), e.g. for the camera '
                       'pipeline to come up'})

    def validate(self) -> None:
        if math.isnan(self.once_z_m) and not self.file:
            build_sequence(self.z_m, self.hold_s, self.times_s)
        if self.wait_subscribers < 0 or self.wait_timeout_s < 0 or self.start_delay_s < 0:
            raise ConfigError('parameters \'wait_subscribers\', \'wait_timeout_s\', '
                              '\'start_delay_s\' must be >= 0')
        if self.wait_for_feedback not in ('', 'camera', 'mocap', 'tof'):
            raise ConfigError("parameter 'wait_for_feedback' must be '', camera, mocap or tof, "
                              f'got {self.wait_for_feedback!r}')
        if self.republish_hz < 0:
            raise ConfigError(f'parameter \'republish_hz\' must be >= 0, got {self.republish_hz}')

    def sequence(self) -> list[tuple[float, float]]:
        if not math.isnan(self.once_z_m):
            seq = [(0.0, float(self.once_z_m))]
            check_sequence(seq)
            return seq
        if self.file:
            return load_sequence_file(self.file)
        return build_sequence(self.z_m, self.hold_s, self.times_s)


def _make_node(**kwargs: Any) -> Any:
    import rclpy
    from geometry_msgs.msg import PointStamped

    from inflasense_common.graph_node import GraphNode

    class SetpointSequenceNode(GraphNode):
        """Publishes the step in force; republishes it; exits when done if asked."""

        def __init__(self) -> None:
            super().__init__('setpoint_sequence', **kwargs)
            self.cfg = declare_config(self, SequenceConfig)
            self.seq = self.cfg.sequence()
            self.once = not math.isnan(self.cfg.once_z_m)
            self._pub = self.create_publisher(PointStamped, '/elongation/setpoint',
                                              qos('/elongation/setpoint'))
            self._t_created = time.monotonic()
            self._t0: float | None = None
            self.clock = StepClock(self)
            self._first_feedback_ns: int | None = None
            self._grid = StepGrid(int(round(TICK_S * 1e9)))
            self._done = False
            self._feedback_seen = not self.cfg.wait_for_feedback
            if self.cfg.wait_for_feedback:
                import importlib

                from .node import FEEDBACK_TOPICS
                topic, type_path = FEEDBACK_TOPICS[self.cfg.wait_for_feedback]
                mod, _, name = type_path.partition(':')

                def seen(msg: Any) -> None:
                    self._feedback_seen = True
                    if self._first_feedback_ns is None:
                        self._first_feedback_ns = to_ns(msg.header.stamp)
                self.create_subscription(getattr(importlib.import_module(mod), name), topic,
                                         seen, qos(topic))
            self._last_idx: int | None = None
            self._last_pub = -math.inf
            self.lockstep = LockstepReporter(self, clock_lead_s=TICK_S)
            self.create_timer(TICK_S, self._tick)
            if self.lockstep.active:
                from rclpy.clock import Clock, ClockType
                self._join_timer = self.create_timer(
                    0.05, self._join, clock=Clock(clock_type=ClockType.STEADY_TIME))
            self.get_logger().info(
                f'{len(self.seq)} setpoint(s): ' +
                ', '.join(f'{t:g} s: {z * 1000:.1f} mm' for t, z in self.seq[:12]))

        def _join(self) -> None:
            """Sim time: take part once the subscribers are there (what goes out before is
            lost), or after wait_timeout_s."""
            waited = time.monotonic() - self._t_created
            if (self._pub.get_subscription_count() < self.cfg.wait_subscribers
                    and waited < self.cfg.wait_timeout_s):
                return
            self._join_timer.cancel()
            self.lockstep.join()

        def _publish(self, z: float, stamp_ns: int | None = None) -> None:
            m = PointStamped()
            if stamp_ns is None:
                m.header.stamp = self.get_clock().now().to_msg()
            else:
                fill_stamp(m.header.stamp, stamp_ns)
            m.header.frame_id = FRAME_BASE
            m.point.z = float(z)
            self._pub.publish(m)

        def _tick(self) -> None:
            if self.clock.sim:
                self._tick_sim()
                return
            now = time.monotonic()
            if self._t0 is None:
                waited = now - self._t_created
                if ((self._pub.get_subscription_count() < self.cfg.wait_subscribers
                     or not self._feedback_seen) and waited < self.cfg.wait_timeout_s):
                    return
                self._t0 = now + self.cfg.start_delay_s
                if waited >= self.cfg.wait_timeout_s:
                    self.get_logger().warning(
                        f'starting after {waited:.1f} s without {self.cfg.wait_subscribers} '
                        'subscriber(s) or the feedback')
            t = now - self._t0
            if t < 0:
                return
            if self.once:
                if self._last_idx is None:
                    self._publish(self.seq[0][1])
                    self._last_idx, self._last_pub = 0, now
                    self.get_logger().info(f'published z = {self.seq[0][1] * 1000:.1f} mm')
                elif now - self._last_pub > 0.3:   # let the reliable sample get delivered
                    rclpy.try_shutdown()
                return
            if self._emit(t, now, None):
                rclpy.try_shutdown()

        def _tick_sim(self) -> None:
            """Sim time: every step of the grid up to now."""
            for s_ns in self._grid.due(self.clock.now_ns()):
                if self._done:
                    return
                self._step_sim(s_ns)

        def _step_sim(self, s_ns: int) -> None:
            """One step on sim time: the setpoint in force a tick ahead, stamped then."""
            ahead_ns = s_ns + int(round(TICK_S * 1e9))
            if self._t0 is None and self._feedback_seen:
                base = (0.0 if self._first_feedback_ns is None
                        else self.clock.stamp_s(self._first_feedback_ns))
                self._t0 = base + self.cfg.start_delay_s
            done = False
            z = ''
            if self._t0 is not None:
                t_ahead = self.clock.stamp_s(ahead_ns)
                if t_ahead - self._t0 >= 0:
                    done = self._emit(t_ahead - self._t0, t_ahead, ahead_ns)
                    cur = setpoint_at(self.seq, t_ahead - self._t0, self.cfg.loop,
                                      self.cfg.hold_s)
                    z = '' if cur is None else repr(cur[1])
            if done:
                self.lockstep.leave()
                self._done = True
                rclpy.try_shutdown()
                return
            # the setpoint in force then, in the report too: the controller takes it from there
            self.lockstep.report(ahead_ns, elongation_setpoint_m=z)

        def _emit(self, t: float, now: float, stamp_ns: int | None) -> bool:
            """Publish the step in force at ``t`` s of the series if it changed or is due again;
            whether the series is done."""
            cur = setpoint_at(self.seq, t, self.cfg.loop, self.cfg.hold_s)
            if cur is None:
                return False
            idx, z = cur
            period = 1.0 / self.cfg.republish_hz if self.cfg.republish_hz > 0 else math.inf
            if idx != self._last_idx or now - self._last_pub >= period:
                if idx != self._last_idx:
                    self.get_logger().info(f'step {idx}: z = {z * 1000:.1f} mm')
                self._publish(z, stamp_ns)
                self._last_idx, self._last_pub = idx, now
            if (self.cfg.exit_when_done and not self.cfg.loop
                    and t >= self.seq[-1][0] + self.cfg.hold_s):
                self.get_logger().info('sequence done')
                return True
            return False

    return SetpointSequenceNode()


def main(argv: Sequence[str] | None = None) -> int:
    """Node (``--ros-args ...``) or one-shot command (``--z-mm Z``)."""
    args = list(sys.argv if argv is None else argv)
    ros_part: list[str] = []
    if '--ros-args' in args:
        k = args.index('--ros-args')
        args, ros_part = args[:k], args[k:]
    ap = argparse.ArgumentParser(prog='setpoint_sequence', description=__doc__.splitlines()[0])
    ap.add_argument('--z-mm', type=float, help='publish this one setpoint (mm) and exit')
    a = ap.parse_args(args[1:])
    if a.z_mm is not None:
        ros_part = (ros_part or ['--ros-args']) + ['-p', f'once_z_m:={a.z_mm / 1000.0!r}']
    return run_node(_make_node, [args[0], *ros_part])


if __name__ == '__main__':
    sys.exit(main())
