"""Play a rosbag2 bag back onto its topics, as ``ros2 bag play``.

Raw bytes with the original timing (divided by --rate) and the recorded QoS. Before the first
message the player spends at least 3.5 s on discovery and waits (bounded by
--discovery-timeout) until its publishers and the subscribers already running have matched each
other, so those subscribers get every message; reliable publishers keep every message until it
is acknowledged, and play ends once they are (at most 5 s). The summary gives the messages
published per topic and names any topic whose type could not be loaded.
"""
from __future__ import annotations

import argparse
import threading

from ..argtypes import non_negative, number, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', help='bag directory, its metadata.yaml, or a .mcap/.db3 file')
    parser.add_argument('-r', '--rate', type=positive, default=1.0,
                        help='playback rate factor (default 1.0)')
    parser.add_argument('-l', '--loop', action='store_true', help='play in a loop')
    parser.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                        help='play only these topics')
    parser.add_argument('--start-offset', type=non_negative, default=0.0, metavar='S',
                        help='start S seconds into the bag')
    parser.add_argument('-d', '--delay', type=non_negative, default=0.0, metavar='S',
                        help='wait S seconds before the first message')
    parser.add_argument('--wait-subscribers', type=number(int, minimum=0), default=0, metavar='N',
                        help='wait until each topic has N subscribers before starting')
    parser.add_argument('--discovery-timeout', type=non_negative, default=10.0, metavar='S',
                        help='bound of the wait for subscribers (default 10 s)')
    parser.add_argument('--clock', type=positive, nargs='?', const=40.0, default=0.0,
                        metavar='HZ', help='publish /clock from the bag\'s time at HZ '
                        '(default 40) for nodes with use_sim_time, as ros2 bag play --clock')


def main(args: argparse.Namespace) -> int:
    from inflasense_bag.player import play_bag, use_fast_acks
    from inflasense_bag.recorder import install_stop_signals
    use_fast_acks()  # before rclpy creates this process's participant
    stop = threading.Event()
    restore = install_stop_signals(stop)
    try:
        result = play_bag(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                          start_offset_s=args.start_offset, delay_s=args.delay,
                          wait_subscribers=args.wait_subscribers,
                          discovery_timeout_s=args.discovery_timeout, clock_hz=args.clock,
                          stop=stop,
                          log=lambda s: print(s, flush=True))
    finally:
        restore()
    for line in result.summary_lines():
        print(line, flush=True)
    return 1 if result.skipped else 0
