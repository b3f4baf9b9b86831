"""Record topics into a rosbag2 bag (MCAP by default), as ``ros2 bag record``.

Subscriptions are raw (no deserialization) with the QoS adapted to the publishers' offers,
which are stored in the metadata (version 9). Topics are subscribed as their publishers appear,
also later ones with -a/-e. Ctrl-C (SIGINT) or SIGTERM ends the recording with a complete bag;
the last line printed gives the message counts. An existing output path is never touched.
"""
from __future__ import annotations

import argparse
import threading
from datetime import datetime
from pathlib import Path

from inflasense_bag.bagio import STORAGES, BagError

from ..argtypes import non_negative, number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    parser.add_argument('-a', '--all', action='store_true', help='record all topics')
    parser.add_argument('-e', '--regex', help='also record topics matching this regex')
    parser.add_argument('-x', '--exclude', help='do not record topics matching this regex')
    parser.add_argument('-o', '--output', help='bag directory to create '
                        '(default rosbag2_YYYY_MM_DD-HH_MM_SS)')
    parser.add_argument('-s', '--storage', choices=STORAGES, default='mcap',
                        help='storage format (default: mcap)')
    parser.add_argument('-d', '--duration', type=non_negative, default=0.0,
                        metavar='S', help='stop after S seconds (default: until Ctrl-C)')
    parser.add_argument('-b', '--max-size', type=number(int, minimum=0), default=0,
                        metavar='BYTES', help='stop when the bag reaches BYTES '
                        '(rosbag2 would split files; default: no limit)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='stamp the messages in the bag with the time of /clock (a lockstep '
                             'simulation) instead of the system clock')
    parser.add_argument('--lockstep', metavar='NAME', default='',
                        help='with --use-sim-time: take part in a lockstep simulation as NAME '
                             '(its sim_node waits until every named topic that has a publisher '
                             'is subscribed)')


def main(args: argparse.Namespace) -> int:
    from inflasense_bag.recorder import Recorder, RecordOptions, install_stop_signals
    out = Path(args.output or datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
    if out.exists() or out.is_symlink():
        raise BagError(f'{out} exists already, not overwriting')
    opts = RecordOptions(topics=tuple(args.topics), all_topics=args.all, regex=args.regex,
                         exclude=args.exclude, storage=args.storage, duration_s=args.duration,
                         max_size_bytes=args.max_size, use_sim_time=args.use_sim_time,
                         lockstep_name=args.lockstep)
    opts.validate()
    stop = threading.Event()
    restore = install_stop_signals(stop)
    try:
        rec = Recorder(out, opts, log=lambda line: print(line, flush=True))
        result = rec.run(stop)
    finally:
        restore()
    for topic, why in sorted(result.skipped.items()):
        print(f'Not recorded: {topic}: {why}', flush=True)
    named = {t if t.startswith('/') else '/' + t for t in args.topics}
    for topic in sorted(named - set(result.counts) - set(result.skipped)):
        print(f'Not recorded: {topic}: no publisher appeared', flush=True)
    print(result.summary(), flush=True)
    return 0
