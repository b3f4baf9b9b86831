"""A tiny node for the launcher's tests: publishes std_msgs/String on ``topic`` at ``rate_hz``.

Built like the real nodes (a frozen config dataclass read with ``declare_config``, ``run_node``)
so that the launcher's graph test exercises the same path: ``--ros-args -r __node:=NAME
--params-file FILE``. It prints ``talker NAME up on TOPIC (pid N)`` on stdout and logs one line on
stderr; with ``crash_after_s`` > 0 a timer raises after that long, so the process exits with an
error (a crashing node); with ``hang_in_teardown`` its ``destroy_node`` never returns.
"""
from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from dataclasses import dataclass, field

from inflasense_common.diagnostics import OK, Diagnostics
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config


@dataclass(frozen=True)
class TalkerConfig:
    topic: str = field(default='/launch_test', metadata={'description': 'topic to publish'})
    rate_hz: float = field(default=20.0, metadata={'description': 'publish rate (Hz)'})
    crash_after_s: float = field(default=0.0, metadata={
        'description': 'raise in a timer after this long (s); 0: never'})
    hang_in_teardown: bool = field(default=False, metadata={
        'description': 'destroy_node blocks for good, as a middleware that hangs in teardown'})

    def validate(self) -> None:
        check(self.rate_hz > 0, 'rate_hz', '> 0', self.rate_hz)


def make_node(**kwargs):
    from rclpy.node import Node
    from std_msgs.msg import String

    class LaunchTalker(Node):
        def __init__(self) -> None:
            super().__init__('launch_talker', **kwargs)
            # After rclpy.init (whose handler this chains to): a talker that is still alive
            # when the launcher escalates to SIGTERM prints where it hangs.
            faulthandler.register(signal.SIGTERM, all_threads=True, chain=True)
            self.cfg = declare_config(self, TalkerConfig)
            self.pub = self.create_publisher(String, self.cfg.topic, 10)
            self.seq = 0
            self.create_timer(1.0 / self.cfg.rate_hz, self._tick)
            self.diagnostics = Diagnostics(self, lambda: (OK, 'talking', {'sent': self.seq}),
                                           period_s=0.5)
            if self.cfg.crash_after_s > 0:
                self.create_timer(self.cfg.crash_after_s, self._crash)
            print(f'talker {self.get_name()} up on {self.cfg.topic} (pid {os.getpid()})',
                  flush=True)
            self.get_logger().info('publishing')

        def _tick(self) -> None:
            self.pub.publish(String(data=f'{self.get_name()} {os.getpid()} {self.seq}'))
            self.seq += 1

        def _crash(self) -> None:
            raise RuntimeError(f'{self.get_name()} crashes on purpose')

        def destroy_node(self) -> None:
            if self.cfg.hang_in_teardown:
                print(f'talker {self.get_name()} hangs in destroy_node', flush=True)
                threading.Event().wait()
            super().destroy_node()

    return LaunchTalker()


def main() -> int:
    return run_node(make_node)


if __name__ == '__main__':
    sys.exit(main())
