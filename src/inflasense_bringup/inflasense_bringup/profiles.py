"""The launch profiles as data, their params files, and the plan that turns them into processes.

A profile names its nodes (node name, module run with ``python -m``, respawn or not) and its
params file in ``config/``. Every node is started as::

    python -m MODULE --ros-args -r __node:=NAME --params-file FILE [-p NAME:PARAM:=VALUE ...]

Params files are in the ROS 2 format (``<node_name>: ros__parameters: {...}``, ``/**`` for every
node); they are checked here before anything starts, so a typo is reported with its file and line
rather than by nine nodes failing at once. ``-p NODE.PARAM:=VALUE`` overrides go to that node only
(rcl's ``node:param`` form: a node-specific file entry would win over a bare ``-p param:=``).

A profile can also come from a YAML file (``--profile-file``), which is how the tests describe
profiles of their own helper nodes::

    description: two talkers
    params: talkers.yaml          # relative to this file; optional
    nodes:
      - {name: talker_a, module: launch_talker}
      - {name: talker_b, module: launch_talker, respawn: true, respawn_delay_s: 0.5}
"""
from __future__ import annotations

import importlib.util
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from inflasense_common.contract import IMAGE_TOPICS, RECORD_TOPICS

from .launcher import LaunchError, ProcessSpec

__all__ = ['NodeSpec', 'Profile', 'PROFILES', 'ParamsFile', 'Override', 'get_profile',
           'load_profile_file', 'config_dir', 'default_params_path', 'load_params_file',
           'parse_override', 'missing_modules', 'node_specs', 'record_spec', 'record_topics',
           'RECORDER', 'SIM_NODE', 'sim_time_overrides']

#: Exit status of a node's ``main()`` (``run_node``) on a configuration error: never respawned.
CONFIG_ERROR_STATUS = 2
#: Environment variable naming another directory of params files than the repository's config/.
CONFIG_DIR_VAR = 'INFLASENSE_CONFIG_DIR'
_WILDCARDS = ('/**', '/*', '**', '*')


@dataclass(frozen=True)
class NodeSpec:
    """One node of a profile.

    Attributes:
        name: the node name (``-r __node:=name``), also its section in the params file.
        module: run with ``python -m``; its ``main()`` returns the exit status.
        respawn: start it again whenever it exits.
        respawn_delay_s: wait before a respawn (s).
        required: ``(parameter, what it is)`` pairs that must be set (non-empty) for it to start.
    """

    name: str
    module: str
    respawn: bool = False
    respawn_delay_s: float = 1.0
    required: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Profile:
    """A set of nodes and the params file they read.

    Attributes:
        name: the profile name (``inflasense launch NAME``).
        description: one line for ``--list``.
        nodes: in start order.
        params_file: a file name in :func:`config_dir`, or a path.
        sim_time: a simulation whose nodes run on sim_node's /clock in lockstep (unless the
            launch asks for real time).
    """

    name: str
    description: str
    nodes: tuple[NodeSpec, ...]
    params_file: str
    sim_time: bool = False


def _sensor(name: str, module: str) -> NodeSpec:
    # Drivers and pure computation restart cleanly: a camera that drops off USB comes back.
    return NodeSpec(name, module, respawn=True, respawn_delay_s=1.0)


_SIM = NodeSpec('sim_node', 'inflasense_sim.node')  # a restart would reset the plant: fail
_CAMERA = _sensor('camera_node', 'inflasense_camera.node')
_FEATURES = _sensor('features_node', 'inflasense_features.node')
_ESTIMATOR = NodeSpec('estimator_node', 'inflasense_estimator.node', respawn=True,
                      required=(('model_path', 'the trained model file of inflasense train'),))
_TOF = _sensor('tof_node', 'inflasense_tof.node')
_MOCAP = _sensor('mocap_node', 'inflasense_mocap_bridge.node')
# Controllers are not respawned: a crashed control loop is a fault to look at, and the launch
# stops rather than papering over it.
_PRESSURE = NodeSpec('pressure_node', 'inflasense_pressure.node')
_ELONGATION = NodeSpec('elongation_ctrl_node', 'inflasense_elongation_ctrl.node')
# A restart would replay the series from its first step.
_SEQUENCE = NodeSpec('setpoint_sequence', 'inflasense_elongation_ctrl.setpoint_sequence')

PROFILES: dict[str, Profile] = {p.name: p for p in (
    Profile('sim', 'the whole closed loop in simulation (hand scenario control, the paper\'s '
            'step series)',
            (_SIM, _CAMERA, _FEATURES, _ESTIMATOR, _TOF, _MOCAP, _PRESSURE, _ELONGATION,
             _SEQUENCE), 'sim.yaml', sim_time=True),
    Profile('sim-collect', 'simulated plant with the collect hand scenario and the sensors, no '
            'controllers (record training data live)',
            (_SIM, _CAMERA, _FEATURES, _TOF, _MOCAP), 'sim-collect.yaml', sim_time=True),
    Profile('hardware', 'the real rig: camera (opencv), LabJack T7 (ToF, valves, pressure), '
            'Vicon',
            (_CAMERA, _FEATURES, _ESTIMATOR, _TOF, _MOCAP, _PRESSURE, _ELONGATION),
            'hardware.yaml'),
)}


def get_profile(name: str) -> Profile:
    """The built-in profile ``name``.

    Raises:
        LaunchError: unknown name; the message lists the valid ones.
    """
    try:
        return PROFILES[name]
    except KeyError:
        raise LaunchError(f'unknown profile {name!r} (expected one of: '
                          f'{", ".join(PROFILES)})') from None


def config_dir() -> Path:
    """The directory of the profiles' params files.

    In this order: ``$INFLASENSE_CONFIG_DIR`` if set; the package's own ``config/`` beside its
    sources (an editable install or a colcon ``--symlink-install``); the package's share
    directory found through the ament index (a colcon install, after sourcing its
    ``setup.bash``); ``<sys.prefix>/share/inflasense_bringup/config``.
    """
    env = os.environ.get(CONFIG_DIR_VAR)
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]       # the package's source directory
    if (package / 'package.xml').is_file() and (package / 'config').is_dir():
        return package / 'config'
    try:
        share = Path(get_package_share_directory('inflasense_bringup')) / 'config'
    except (PackageNotFoundError, ValueError):
        share = None
    if share is not None and share.is_dir():
        return share
    return Path(sys.prefix) / 'share' / 'inflasense_bringup' / 'config'


def default_params_path(profile: Profile) -> Path:
    path = Path(profile.params_file)
    return path if path.is_absolute() else config_dir() / path


# -- profile files -------------------------------------------------------------------------

_NODE_KEYS = {'name', 'module', 'respawn', 'respawn_delay_s', 'required'}


def load_profile_file(path: str | Path) -> Profile:
    """A profile described by a YAML file (see the module docstring).

    Raises:
        LaunchError: the file is missing, not YAML, or not of that form (the message says
            which entry and what was expected).
    """
    path = Path(path)
    data = _read_yaml(path, 'profile file')
    if not isinstance(data, dict) or not isinstance(data.get('nodes'), list) or \
            not data['nodes']:
        raise LaunchError(f'profile file {path}: expected a mapping with a non-empty list '
                          "'nodes' of {name: ..., module: ...} entries")
    unknown = set(data) - {'description', 'params', 'nodes', 'name'}
    if unknown:
        raise LaunchError(f'profile file {path}: unknown keys {sorted(unknown)} (expected '
                          'name, description, params, nodes)')
    nodes = []
    for i, entry in enumerate(data['nodes']):
        where = f'profile file {path}: nodes[{i}]'
        if not isinstance(entry, dict) or not isinstance(entry.get('name'), str) or \
                not isinstance(entry.get('module'), str):
            raise LaunchError(f'{where}: expected a mapping with string keys name and module')
        bad = set(entry) - _NODE_KEYS
        if bad:
            raise LaunchError(f'{where}: unknown keys {sorted(bad)} (expected one of '
                              f'{sorted(_NODE_KEYS)})')
        delay = entry.get('respawn_delay_s', 1.0)
        if not isinstance(delay, int | float) or isinstance(delay, bool) or delay < 0:
            raise LaunchError(f'{where}: respawn_delay_s must be a number >= 0, got {delay!r}')
        required = entry.get('required', [])
        if not isinstance(required, list) or not all(isinstance(r, str) for r in required):
            raise LaunchError(f'{where}: required must be a list of parameter names')
        nodes.append(NodeSpec(entry['name'], entry['module'], bool(entry.get('respawn', False)),
                              float(delay), tuple((r, 'required') for r in required)))
    _check_unique([n.name for n in nodes], f'profile file {path}')
    params = data.get('params')
    if params is None:
        params_file = ''
    elif isinstance(params, str):
        params_file = str((path.parent / params).resolve())
    else:
        raise LaunchError(f'profile file {path}: params must be a file name, got {params!r}')
    return Profile(str(data.get('name', path.stem)), str(data.get('description', '')),
                   tuple(nodes), params_file)


def _check_unique(names: Sequence[str], where: str) -> None:
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise LaunchError(f'{where}: node names must be unique: {", ".join(dupes)}')


def _read_yaml(path: Path, what: str) -> Any:
    if not path.is_file():
        raise LaunchError(f'{what} {path} does not exist' if not path.exists()
                          else f'{what} {path} is not a file')
    try:
        return yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.MarkedYAMLError as exc:
        raise LaunchError(_yaml_error(path, exc)) from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise LaunchError(f'{what} {path}: not YAML: {exc}') from None


def _yaml_error(path: Path, exc: yaml.MarkedYAMLError) -> str:
    mark = exc.problem_mark or exc.context_mark
    where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
    problem = exc.problem or exc.context or 'error'
    return f'{path}: invalid YAML{where}: {problem}'


# -- params files --------------------------------------------------------------------------

@dataclass(frozen=True)
class ParamsFile:
    """A checked ROS 2 params file.

    Attributes:
        path: the file (absolute).
        sections: per section name (``camera_node``, ``/**`` ...), its parameters flattened to
            dotted names as rclpy sees them.
    """

    path: Path
    sections: Mapping[str, Mapping[str, Any]]

    def for_node(self, node: str) -> dict[str, Any]:
        """The parameters the file gives ``node`` (wildcard sections first, then its own)."""
        out: dict[str, Any] = {}
        for key in sorted(self.sections, key=lambda k: _section_applies(k, node) or 0):
            if _section_applies(key, node):
                out.update(self.sections[key])
        return out


def _section_applies(key: str, node: str) -> int:
    """0 if section ``key`` does not apply to ``node``, else its precedence (wildcard < own)."""
    if key in _WILDCARDS:
        return 1
    if key.lstrip('/') in (node, '**/' + node):
        return 2
    return 0


_FORM = '"<node_name>:\\n  ros__parameters:\\n    name: value" (or {} for none)'


def load_params_file(path: str | Path) -> ParamsFile:
    """Read and check a ROS 2 params file as rcl would parse it.

    Raises:
        LaunchError: missing file, a YAML error (with its line), or a section that is not in
            ``<node_name>: ros__parameters: {...}`` form, or a value rcl cannot take.
    """
    path = Path(path).resolve()
    if not path.is_file():
        raise LaunchError(f'params file {path} does not exist' if not path.exists()
                          else f'params file {path} is not a file')
    try:
        root = yaml.compose(path.read_text(encoding='utf-8'), Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        raise LaunchError(_yaml_error(path, exc)) from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise LaunchError(f'params file {path}: not YAML: {exc}') from None
    if root is None:
        raise LaunchError(f'params file {path} is empty: expected sections {_FORM}')
    if not isinstance(root, yaml.MappingNode):
        raise LaunchError(f'params file {path}: line {root.start_mark.line + 1}: expected '
                          f'sections {_FORM}')
    sections: dict[str, dict[str, Any]] = {}
    for key_node, value_node in root.value:
        line = key_node.start_mark.line + 1
        name = key_node.value
        keys = ([k.value for k, _ in value_node.value]
                if isinstance(value_node, yaml.MappingNode) else None)
        if keys != ['ros__parameters']:
            raise LaunchError(f'params file {path}: line {line}: section {name!r} is not in '
                              f'the form {_FORM}')
        pnode = value_node.value[0][1]
        if not isinstance(pnode, yaml.MappingNode):
            raise LaunchError(f'params file {path}: line {line}: ros__parameters of {name!r} '
                              f'must be a mapping of parameters (use {{}} for none), got '
                              f'{_node_kind(pnode)}')
        # Each section's values on their own (the node tree keeps the lines for messages).
        params = yaml.safe_load(yaml.serialize(pnode))
        flat: dict[str, Any] = {}
        _flatten(params, '', flat, f'params file {path}: section {name!r}')
        sections[str(name)] = flat
    return ParamsFile(path, sections)


def _node_kind(node: yaml.Node) -> str:
    if isinstance(node, yaml.SequenceNode):
        return 'a list'
    return repr(node.value) if node.value else 'nothing'


def _flatten(params: Mapping[Any, Any], prefix: str, out: dict[str, Any], where: str) -> None:
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(value, name + '.', out, where)
            continue
        _check_value(name, value, where)
        out[name] = value


def _check_value(name: str, value: Any, where: str) -> None:
    scalar = (bool, int, float, str)
    if value is None or isinstance(value, scalar):
        return
    if isinstance(value, list):
        kinds = {type(v) for v in value}
        if all(k in scalar for k in kinds) and len(kinds) <= 1:
            return
        raise LaunchError(f'{where}: parameter {name!r}: a list must hold values of one type '
                          f'(bool, int, float or str), got {value!r}')
    raise LaunchError(f'{where}: parameter {name!r}: {type(value).__name__} values are not '
                      f'ROS parameters, got {value!r}')


# -- overrides -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Override:
    """A ``-p NODE.PARAM:=VALUE`` override: VALUE is YAML, as for ``ros2 run -p``."""

    node: str
    param: str
    text: str
    value: Any

    def ros_arg(self) -> str:
        return f'{self.node}:{self.param}:={self.text}'


_OVERRIDE = re.compile(r'^([A-Za-z_][A-Za-z0-9_]*)\.([A-Za-z_][A-Za-z0-9_.]*):=(.*)$', re.S)


def parse_override(text: str) -> Override:
    """Parse ``NODE.PARAM:=VALUE``.

    Raises:
        LaunchError: not of that form, or VALUE is not YAML.
    """
    m = _OVERRIDE.match(text)
    if not m:
        raise LaunchError(f'parameter override {text!r} is not of the form NODE.PARAM:=VALUE '
                          '(e.g. camera_node.backend:=opencv)')
    node, param, raw = m.groups()
    try:
        value = yaml.safe_load(raw) if raw.strip() else ''
    except yaml.YAMLError:
        raise LaunchError(f'parameter override {text!r}: value {raw!r} is not YAML') from None
    _check_value(param, value, f'parameter override {text!r}')
    return Override(node, param, raw, value)


# -- the plan ------------------------------------------------------------------------------

def missing_modules(nodes: Sequence[NodeSpec]) -> dict[str, str]:
    """Per node whose module cannot be run, why (module missing, or its package fails)."""
    out: dict[str, str] = {}
    for node in nodes:
        try:
            found = importlib.util.find_spec(node.module) is not None
            why = f'module {node.module} not found'
        except ModuleNotFoundError as exc:
            found, why = False, f'module {node.module} not found ({exc})'
        except Exception as exc:  # its package fails on import: say so, do not crash
            found, why = False, f'module {node.module} cannot be imported: {exc!r}'
        if not found:
            out[node.name] = why
    return out


def _check_nodes(profile: Profile, names: Sequence[str], what: str) -> None:
    known = {n.name for n in profile.nodes}
    unknown = sorted(set(names) - known)
    if unknown:
        raise LaunchError(f'{what} names {", ".join(unknown)}, not a node of profile '
                          f'{profile.name!r} (its nodes: {", ".join(sorted(known))})')


def _runs_run_node(module: str) -> bool:
    """Whether ``module`` is one of the project's node modules (``inflasense_*``), whose
    ``main`` is ``run_node`` (which takes SIGINT/SIGTERM held blocked across exec); any other
    module gets them as usual."""
    return module.startswith('inflasense_')


def node_specs(profile: Profile, params: ParamsFile | None, overrides: Sequence[Override] = (),
               *, skip: Sequence[str] = (), env: Mapping[str, str] | None = None,
               python: str = sys.executable) -> list[ProcessSpec]:
    """The processes of ``profile``: one per node, minus ``skip``.

    Raises:
        LaunchError: an override or ``skip`` names no node of the profile, or a node lacks a
            required parameter.
    """
    _check_nodes(profile, [o.node for o in overrides], 'a parameter override')
    _check_nodes(profile, skip, '--skip')
    specs = []
    for node in profile.nodes:
        if node.name in skip:
            continue
        mine = [o for o in overrides if o.node == node.name]
        values = params.for_node(node.name) if params is not None else {}
        values.update({o.param: o.value for o in mine})
        for pname, what in node.required:
            if values.get(pname) in (None, ''):
                where = params.path if params is not None else 'a params file'
                raise LaunchError(
                    f'{node.name} needs parameter {pname} ({what}): set it in {where} or pass '
                    f'-p {node.name}.{pname}:=VALUE (or --skip {node.name})')
        argv = [python, '-m', node.module, '--ros-args', '-r', f'__node:={node.name}']
        if params is not None:
            argv += ['--params-file', str(params.path)]
        for o in mine:
            argv += ['-p', o.ros_arg()]
        lockstep_sim = any(o.param == 'duration_s' and o.node == SIM_NODE for o in mine)
        specs.append(ProcessSpec(node.name, tuple(argv), respawn=node.respawn,
                                 respawn_delay_s=node.respawn_delay_s,
                                 final_codes=frozenset({CONFIG_ERROR_STATUS}), env=env,
                                 hold_signals=_runs_run_node(node.module),
                                 ends_launch=lockstep_sim))
    return specs


#: the node of a sim profile that owns /clock
SIM_NODE = _SIM.name


#: the recorder's node name in a lockstep launch (a participant: see record_spec)
RECORDER = 'recorder'


def sim_time_overrides(profile: Profile, started: Sequence[str], *, lockstep: bool,
                       duration_s: float | None = None,
                       recording: bool = False) -> list[Override]:
    """The parameters that put a sim profile in lockstep or in real time.

    Lockstep: sim_node waits for every other started node of the profile (each one reports on
    /sim/lockstep, and the recorder when ``recording``) and stops after ``duration_s`` of sim
    time; the others run with ``use_sim_time``. Real time: sim_node on the wall clock, the
    others too. Nothing for a profile without sim time (the hardware never runs on sim time).
    """
    if not profile.sim_time or SIM_NODE not in started:
        return []
    if not lockstep:
        return [Override(SIM_NODE, 'lockstep', 'false', False)]
    others = [n for n in started if n != SIM_NODE]
    waits = others + ([RECORDER] if recording else [])
    out = [Override(SIM_NODE, 'lockstep', 'true', True),
           Override(SIM_NODE, 'lockstep_participants', '[' + ', '.join(waits) + ']', waits)]
    if duration_s is not None:
        out.append(Override(SIM_NODE, 'duration_s', repr(float(duration_s)), float(duration_s)))
    out += [Override(n, 'use_sim_time', 'true', True) for n in others]
    return out


def record_topics(images: bool) -> tuple[str, ...]:
    """The contract topics ``--record`` records (the camera's ~30 MB/s only with images)."""
    return RECORD_TOPICS + (IMAGE_TOPICS if images else ())


def record_spec(bag: str | Path, images: bool, *, env: Mapping[str, str] | None = None,
                python: str = sys.executable, use_sim_time: bool = False) -> ProcessSpec:
    """The recorder child of ``--record``: started first, stopped last, after the nodes.

    Raises:
        LaunchError: ``bag`` exists already (a recording is never overwritten), or its parent
            directory does not exist.
    """
    bag = Path(bag)
    if bag.exists() or bag.is_symlink():
        raise LaunchError(f'{bag} exists already, not overwriting (choose another --record '
                          'path)')
    if not bag.absolute().parent.is_dir():
        raise LaunchError(f'--record {bag}: directory {bag.absolute().parent} does not exist')
    argv = (python, '-m', 'inflasense_bringup.cli', 'record', '-o', str(bag),
            *(('--use-sim-time', '--lockstep', RECORDER) if use_sim_time else ()),
            *record_topics(images))
    return ProcessSpec('record', argv, stop_last=True, env=env)
