"""Start a launch profile: one process per node, prefixed output, respawn, clean shutdown.

Profiles: sim (the closed loop in simulation), sim-collect (plant and sensors for recording
training data), hardware (the real rig); --list shows their nodes. Each node reads
config/PROFILE.yaml (ROS 2 params-file format) unless --config names another file; -p
NODE.PARAM:=VALUE overrides one parameter of one node. Ctrl-C (SIGINT) or SIGTERM stops the
nodes (SIGINT, then SIGTERM, then SIGKILL after timeouts), then the recorder of --record.
The exit status is 0 when every node ran and stopped cleanly, 1 naming the node that did not.
A node whose middleware teardown overran after it had stopped and closed (its watchdog ends it
and prints every thread's stack) is a warning, not a failure.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from inflasense_common.ros_env import node_env, ros_env

from ..launcher import Launcher, LaunchError, ProcessSpec
from ..profiles import (
    PROFILES,
    SIM_NODE,
    Profile,
    default_params_path,
    get_profile,
    load_params_file,
    load_profile_file,
    missing_modules,
    node_specs,
    parse_override,
    record_spec,
    sim_time_overrides,
)

__all__ = ['add_arguments', 'main']


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number of seconds: {text!r}') from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f'must be > 0 s, got {text}')
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('profile', nargs='?', metavar='PROFILE',
                        help=f'one of: {", ".join(PROFILES)}')
    parser.add_argument('--profile-file', metavar='FILE',
                        help='a profile described in YAML (nodes, modules, respawn, params) '
                             'instead of a built-in one')
    parser.add_argument('--config', metavar='FILE',
                        help='params file for the nodes (default: config/PROFILE.yaml)')
    parser.add_argument('-p', '--param', action='append', default=[],
                        metavar='NODE.PARAM:=VALUE',
                        help='override one parameter of one node (VALUE is YAML); repeatable')
    parser.add_argument('--skip', action='append', default=[], metavar='NODE',
                        help='do not start this node of the profile; repeatable')
    parser.add_argument('--duration', type=_duration, metavar='S',
                        help='run S seconds, then shut down cleanly (a sim profile in lockstep: '
                             'S seconds of sim time; the real-time factor is logged)')
    parser.add_argument('--realtime', action='store_true',
                        help='sim profiles: run the simulator against the wall clock and the '
                             'nodes on the system clock instead of in lockstep on /clock')
    parser.add_argument('--record', metavar='BAG',
                        help='record the contract topics to this new bag while running')
    parser.add_argument('--images', action='store_true',
                        help='with --record: record the camera images and camera_info too '
                             '(about 30 MB/s)')
    parser.add_argument('--keep-going', action='store_true',
                        help='keep the other nodes running when one fails (the exit status '
                             'still reports it)')
    parser.add_argument('--list', action='store_true',
                        help='list the profiles and their nodes, then exit')
    parser.add_argument('--print', action='store_true', dest='print_only',
                        help='print the processes PROFILE would start, then exit')


def _list_profiles() -> int:
    for profile in PROFILES.values():
        print(f'{profile.name}: {profile.description}')
        print(f'  params file: {default_params_path(profile)}')
        for node in profile.nodes:
            print(f'  {_node_line(node.name, node.module, node.respawn, node.respawn_delay_s)}')
    return 0


def _node_line(name: str, module: str, respawn: bool, delay_s: float) -> str:
    how = f'respawn after {delay_s:g} s' if respawn else 'no respawn'
    return f'{name:<22} {module:<46} {how}'


def _print_plan(profile: Profile, params_path: Path | None, specs: list[ProcessSpec]) -> None:
    print(f'profile {profile.name}: {profile.description}'.rstrip(': '))
    print(f'params file: {params_path if params_path is not None else "(none)"}')
    missing = missing_modules([n for n in profile.nodes if n.name in {s.name for s in specs}])
    for spec in specs:
        how = f'respawn after {spec.respawn_delay_s:g} s' if spec.respawn else 'no respawn'
        if spec.stop_last:
            how = 'started first, stopped last'
        if spec.name in missing:
            how += f'; cannot start: {missing[spec.name]}'
        print(f'{spec.name} ({how}):')
        print(f'  {shlex.join(spec.argv)}')


def main(args: argparse.Namespace) -> int:
    if args.list:
        return _list_profiles()
    if args.profile_file and args.profile:
        raise LaunchError('give a PROFILE or --profile-file, not both')
    if args.profile_file:
        profile = load_profile_file(args.profile_file)
    elif args.profile:
        profile = get_profile(args.profile)
    else:
        raise LaunchError(f'which profile? one of: {", ".join(PROFILES)} (or --list, '
                          '--profile-file FILE)')
    if args.images and not args.record:
        raise LaunchError('--images only applies to --record BAG')

    if args.config:
        params_path: Path | None = Path(args.config)
    elif profile.params_file:
        params_path = default_params_path(profile)
    else:
        params_path = None
    params = load_params_file(params_path) if params_path is not None else None
    if args.realtime and not profile.sim_time:
        raise LaunchError(f'--realtime applies to the sim profiles; {profile.name} runs on the '
                          'system clock anyway')
    started_names = [n.name for n in profile.nodes if n.name not in args.skip]
    lockstep = profile.sim_time and not args.realtime and SIM_NODE in started_names
    # the user's -p come after: they win over these
    overrides = sim_time_overrides(profile, started_names, lockstep=not args.realtime,
                                   duration_s=args.duration if lockstep else None,
                                   recording=bool(args.record))
    overrides += [parse_override(text) for text in args.param]
    env = ros_env()
    specs = node_specs(profile, params, overrides, skip=args.skip, env=node_env(env))
    if not specs:
        raise LaunchError(f'nothing to launch: every node of profile {profile.name} is skipped')
    if args.record:
        specs.insert(0, record_spec(args.record, args.images, env=env, use_sim_time=lockstep))
    if args.print_only:
        _print_plan(profile, params.path if params is not None else None, specs)
        return 0

    if params is not None:
        known = {n.name for n in profile.nodes}
        for section in params.sections:
            if section.lstrip('/') not in known and '*' not in section:
                _log(f'warning: {params.path} has a section {section!r}, which is no node of '
                     f'profile {profile.name}')
    started = [n for n in profile.nodes if n.name not in args.skip]
    missing = missing_modules(started)
    for name, why in missing.items():
        _log(f'{name} failed to start: {why}')
    if missing and not args.keep_going:
        whys = '; '.join(f'{name}: {why}' for name, why in missing.items())
        raise LaunchError(f'nodes cannot start ({whys}); nothing started')
    specs = [s for s in specs if s.name not in missing]
    where = f', params {params.path}' if params is not None else ''
    _log(f'profile {profile.name}: {len(specs)} processes{where}')
    if lockstep:
        _log('lockstep on sim time' + (f': {args.duration:g} s of sim time, then sim_node ends '
                                       'the launch' if args.duration else ''))
    # in lockstep sim_node counts the sim seconds and ends the launch
    result = Launcher(specs, fail_fast=not args.keep_going).run(
        None if lockstep else args.duration)
    failures = [f'{name} failed to start ({why})' for name, why in missing.items()]
    for o in result.outcomes.values():
        if o.failure:
            why = f' (its last line: {o.last_line})' if o.last_line else ''
            failures.append(f'{o.name} {o.failure}{why}')
    if failures:
        raise LaunchError('; '.join(failures))
    cut = [o.name for o in result.outcomes.values() if o.teardown_cut_short]
    note = (f'; the watchdog cut short the middleware teardown of {", ".join(cut)} '
            f'({"warnings" if len(cut) > 1 else "a warning"} above)' if cut else '')
    _log(f'done ({result.reason}): every process stopped cleanly{note}')
    return 0


def _log(message: str) -> None:
    print(f'[launch] {message}', file=sys.stderr, flush=True)
