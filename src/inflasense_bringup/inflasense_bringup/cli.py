"""The ``inflasense`` command: ros2-style verbs over the node graph and its bags.

Each verb is a module of :mod:`inflasense_bringup.verbs` with ``add_arguments(parser)`` and
``main(args) -> int``; its help line is the first line of its docstring. Errors meant for the
user (``InflasenseError``, missing files, refused overwrites) are printed on one line and give
exit status 1, never a traceback; Ctrl-C gives 130 (SIGINT).
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from inflasense_common.errors import InflasenseError
from inflasense_common.ros_env import apply_localhost_default

VERBS = ('launch', 'record', 'play', 'echo', 'hz', 'info', 'generate', 'train', 'evaluate',
         'paper', 'ablation', 'results', 'bench', 'tof', 'camera', 'mocap', 'identify',
         'lidfit')


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='inflasense',
        description='Vision-based proprioception for a soft inflatable actuator (ROS 2 Jazzy).')
    sub = parser.add_subparsers(dest='verb', metavar='VERB')
    sub.required = True
    for verb in VERBS:
        mod = importlib.import_module('inflasense_bringup.verbs.' + verb.replace('-', '_'))
        doc = (mod.__doc__ or '').strip().splitlines()
        p = sub.add_parser(verb, help=doc[0] if doc else '', description=(mod.__doc__ or ''),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    apply_localhost_default()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._main(args) or 0)
    except KeyboardInterrupt:
        return 130
    except InflasenseError as exc:
        print(f'inflasense {args.verb}: error: {exc}', file=sys.stderr)
        return 1
    except (FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError,
            NotADirectoryError) as exc:
        print(f'inflasense {args.verb}: error: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
