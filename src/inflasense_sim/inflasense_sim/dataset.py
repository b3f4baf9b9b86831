"""Simulated data sets written straight to a bag, without running the node graph.

The plant runs its scenario at 1 kHz; at each stream's rate the same sensor models and the same
message builders as the live nodes turn the state into messages: /camera/image_raw and
/camera/camera_info (the renderer), /mocap/pose and /mocap/shape (200 Hz), /tof/range (50 Hz),
/sim/state, /sim/pose and /sim/pressure (200 Hz). Header stamps are capture times on a fixed
epoch (the same bag for the same arguments); the log time of every message is its stamp. Frames are
rendered in a worker pool with one seed per frame, so the result does not depend on the number
of workers. A small ``generate.json`` beside the bag's metadata says what was generated
(scenario, seed, the undisturbed span of ``lateral``).
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from inflasense_bag.bagio import BagError, BagReader, BagWriter
from inflasense_camera.calibration import CameraCalibration, fill_camera_info
from inflasense_camera.config import CameraConfig
from inflasense_common.errors import InflasenseError
from inflasense_common.images import array_to_image
from inflasense_common.lockstep import SIM_EPOCH_NS
from inflasense_common.stamps import fill_stamp
from inflasense_mocap_bridge.backends import MocapSample
from inflasense_mocap_bridge.node import MocapConfig, base_transform, pose_msg
from inflasense_tof.backends import RangeReading
from inflasense_tof.node import TofConfig, range_msg

from .faults import FaultError, check_fault
from .nuisance import NuisanceParams, describe, parse_nuisances
from .pattern import DEFAULT_LID_LAYOUT, PATTERN_SEED, lid_pattern
from .scenarios import SCENARIOS, Simulation, with_nuisance
from .state import STATE_BATCH, STATE_LABEL, SimState

#: stamps of a generated bag start here, as those of a lockstep run: fixed, so bags are
#: reproducible
EPOCH_NS = SIM_EPOCH_NS
META_FILE = 'generate.json'
#: the lid's stencil beside every generated bag (:class:`inflasense_estimator.lidfit.LidPattern`)
LID_PATTERN_FILE = 'lid_pattern.yaml'


class GenerateError(InflasenseError):
    """Arguments of ``generate`` that cannot make a data set."""


@dataclass(frozen=True)
class GenerateSpec:
    """What to generate (rates in Hz)."""

    scenario: str
    frames: int
    seed: int = 0
    rate_hz: float = 10.0          # [S] the paper saved images at 10 Hz
    storage: str = 'mcap'
    tof_rate_hz: float = 50.0
    mocap_rate_hz: float = 200.0   # [S] Vicon at 200 Hz
    state_rate_hz: float = 200.0   # /sim/state, /sim/pose, /sim/pressure as sim_node
    encoding: str = 'mono8'
    nuisances: str = 'all'         # the rig's nuisances (inflasense_sim.nuisance)
    fault: str = ''                # an unseen condition (inflasense_sim.faults); '': none
    fault_at_s: float = 0.0        # from this time of the run (s)
    lid_layout: str = DEFAULT_LID_LAYOUT   # how the lid is painted (pattern.LID_LAYOUTS)

    def validate(self) -> None:
        if self.scenario not in SCENARIOS:
            raise GenerateError(f'unknown scenario {self.scenario!r} '
                               f'(expected one of: {", ".join(SCENARIOS)})')
        if not isinstance(self.frames, int) or self.frames <= 0:
            raise GenerateError(f'--frames must be a positive integer, got {self.frames!r}')
        for name in ('rate_hz', 'tof_rate_hz', 'mocap_rate_hz', 'state_rate_hz'):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 1000.0):
                raise GenerateError(f'{name} must be in (0, 1000] Hz, got {v!r}')
        if self.encoding not in ('mono8', 'bgr8'):
            raise GenerateError(f"encoding must be 'mono8' or 'bgr8', got {self.encoding!r}")
        parse_nuisances(self.nuisances)
        from .pattern import check_lid_layout
        try:
            check_lid_layout(self.lid_layout)
        except ValueError as exc:
            raise GenerateError(str(exc)) from None
        try:
            check_fault(self.fault, self.fault_at_s)
        except FaultError as exc:
            raise GenerateError(str(exc)) from None

    @property
    def duration_s(self) -> float:
        return self.frames / self.rate_hz


TOPICS = {
    '/camera/image_raw': 'sensor_msgs/msg/Image',
    '/camera/camera_info': 'sensor_msgs/msg/CameraInfo',
    '/mocap/pose': 'geometry_msgs/msg/PoseStamped',
    '/mocap/shape': 'geometry_msgs/msg/PoseArray',
    '/tof/range': 'sensor_msgs/msg/Range',
    '/sim/state': 'std_msgs/msg/Float64MultiArray',
    '/sim/pose': 'geometry_msgs/msg/PoseStamped',
    '/sim/pressure': 'sensor_msgs/msg/FluidPressure',
}


def camera_info_msg(info: dict[str, Any], t_ns: int, frame_id: str,
                    camera_name: str = '') -> Any:
    """sensor_msgs/CameraInfo from the renderer's ``camera_info()`` dict, filled as camera_node
    fills it (``inflasense_camera.calibration``)."""
    from sensor_msgs.msg import CameraInfo

    msg = fill_camera_info(CameraInfo(), CameraCalibration.from_dict(info, camera_name))
    fill_stamp(msg.header.stamp, t_ns)
    msg.header.frame_id = frame_id
    return msg


# -- the work of one camera frame (in a worker process) -------------------------------------
class _Streams:
    """Sensor models and message builders of one worker: the nodes' own builders."""

    def __init__(self, spec: GenerateSpec, renderer: Any) -> None:
        from inflasense_mocap_bridge.node import shape_msg

        from .mocap_model import MocapModel
        from .node import pressure_msg, sim_pose_msg, state_msg
        from .plant import PlantParams
        from .tof_model import TofModel, TofParams
        self.spec = spec
        self.renderer = renderer
        self.info = renderer.camera_info()
        self.cam_cfg = CameraConfig(seed=spec.seed)
        self.params = PlantParams()
        self.tof_cfg = TofConfig(seed=spec.seed)
        self.moc_cfg = MocapConfig(seed=spec.seed)
        self.tof = TofModel(TofParams(max_convergence_ms=self.tof_cfg.max_convergence_ms))
        self.mocap = MocapModel(seed=spec.seed)
        self.to_base = base_transform(self.moc_cfg)
        self.MocapSample, self.pose_msg, self.shape_msg = MocapSample, pose_msg, shape_msg
        self.RangeReading, self.range_msg = RangeReading, range_msg
        self.pressure_msg, self.sim_pose_msg = pressure_msg, sim_pose_msg
        self.state_msg = state_msg


_WORKER: dict[str, _Streams] = {}


def _init_worker(factory: Callable[[int], Any], spec: GenerateSpec, pooled: bool = False) -> None:
    if pooled:
        # one thread per worker: the pool already fills the cores, OpenCV's own threads would
        # only fight over them
        import cv2
        cv2.setNumThreads(1)
    _WORKER['streams'] = _Streams(spec, factory(spec.seed))


def frame_rng(seed: int, index: int, stream: int) -> np.random.Generator:
    """The randomness of the sensor samples up to camera frame ``index`` (per stream),
    independent of the worker that makes them."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream), int(index)]))


def _frame_job(index: int, snaps: list[tuple]) -> tuple[list[tuple[str, int, bytes]], dict]:
    """Messages of frame ``index``: the sensor samples since the previous frame, then the frame.

    ``snaps``: plant snapshots ``(kinds, t_ns, heights, p_gauge, hand_xy, hand_tilt,
    nuisances)`` in time order; the last one is the camera's.
    """
    from rclpy.serialization import serialize_message

    from .mocap_model import SHAPE_STREAM
    from .plant import build_state
    w = _WORKER['streams']
    seed = w.spec.seed
    tof_rng, moc_rng = frame_rng(seed, index, 0x70F), frame_rng(seed, index, 0xF1C0)
    shape_rng = frame_rng(seed, index, SHAPE_STREAM)
    out: list[tuple[str, int, bytes]] = []
    status: dict[int, int] = {}
    st = None
    # /sim/state goes out as sim_node sends it: STATE_BATCH states a message, logged at the
    # newest one's time; a part batch when a frame ends (or another stream comes first)
    batch: list[Any] = []

    def flush_states() -> None:
        if batch:
            out.append(('/sim/state', batch[-1].t_ns, serialize_message(w.state_msg(batch))))
            batch.clear()
    for kinds, t_ns, hs, p_g, hand_xy, hand_tilt, nu in snaps:
        st = with_nuisance(build_state(w.params, hs, p_g, t_ns, hand_xy, hand_tilt), nu)
        msgs = []
        if 'state' in kinds:
            batch.append(st)
            if len(batch) == STATE_BATCH:
                flush_states()
            msgs += [('/sim/pose', w.sim_pose_msg(st)), ('/sim/pressure', w.pressure_msg(st))]
        elif batch:
            flush_states()                 # log time order: the states before this stream
        if 'mocap' in kinds:
            pos, quat = w.mocap.measure(st, moc_rng)
            shape = w.mocap.measure_shape(st, shape_rng)
            sample = w.to_base(w.MocapSample(pos, quat, t_ns, False, 0, shape))
            msgs += [('/mocap/pose', w.pose_msg(sample, w.moc_cfg.frame_id)),
                     ('/mocap/shape', w.shape_msg(sample, w.moc_cfg.frame_id))]
        if 'tof' in kinds:
            m = w.tof.measure(st, tof_rng)
            status[m.status] = status.get(m.status, 0) + 1
            r = w.range_msg(w.RangeReading(m.range_mm, m.status, t_ns), w.tof_cfg)
            if r is not None:
                msgs.append(('/tof/range', r))
        out += [(topic, t_ns, serialize_message(m)) for topic, m in msgs]
    flush_states()
    assert st is not None and 'cam' in snaps[-1][0]
    # the frame noise as the live SimCamera draws it: the same state gives the same image
    img = w.renderer.render(st, np.random.default_rng([w.cam_cfg.seed, st.t_ns]),
                            encoding=w.spec.encoding)
    msg = array_to_image(img, w.spec.encoding)
    fill_stamp(msg.header.stamp, st.t_ns)
    msg.header.frame_id = w.cam_cfg.frame_id
    out.append(('/camera/image_raw', st.t_ns, serialize_message(msg)))
    info = camera_info_msg(w.info, st.t_ns, w.cam_cfg.frame_id, w.cam_cfg.camera_name)
    out.append(('/camera/camera_info', st.t_ns, serialize_message(info)))
    return out, status


def default_renderer(seed: int) -> Any:
    """The renderer of the simulated camera (imported here: it is the heavy part)."""
    from .camera_model import FisheyeRenderer
    return FisheyeRenderer(seed=seed)


def renderer_with(kwargs: dict[str, Any], seed: int) -> Any:
    """The simulated camera with other ``FisheyeRenderer`` arguments (``kwargs``); with
    ``functools.partial`` over the dict, a renderer factory that pickles into the workers."""
    from .camera_model import FisheyeRenderer
    return FisheyeRenderer(seed=seed, **kwargs)


def _period_ns(hz: float) -> float:
    return 1e9 / hz


def _simulation(spec: GenerateSpec, params: NuisanceParams | None = None) -> Simulation:
    enabled = parse_nuisances(spec.nuisances)
    params = replace(params, enabled=enabled) if params else NuisanceParams(enabled=enabled)
    return Simulation(spec.scenario, spec.seed, nuisances=params, fault=spec.fault,
                      fault_at_s=spec.fault_at_s)


def _simulate(spec: GenerateSpec, nuisance_params: NuisanceParams | None = None
              ) -> Iterator[tuple[int, list[tuple]]]:
    """Run the plant; per camera frame yield (index, snapshots since the previous frame).

    A snapshot is what :func:`~inflasense_sim.plant.build_state` needs, so that the states are
    built (and measured, and rendered) in the workers; the plant itself runs here, in order.
    """
    sim = _simulation(spec, nuisance_params)
    pl = sim.plant
    dt_ns = int(round(pl.p.dt_s * 1e9))
    periods = {'state': _period_ns(spec.state_rate_hz), 'mocap': _period_ns(spec.mocap_rate_hz),
               'tof': _period_ns(spec.tof_rate_hz), 'cam': _period_ns(spec.rate_hz)}
    count = {k: 0 for k in periods}
    snaps: list[tuple] = []
    while count['cam'] < spec.frames:
        due = {k: count[k] * p for k, p in periods.items()}
        # the plant step at or after the next event (stamps land on plant steps)
        sim.advance_to(int(math.ceil(min(due.values()) / dt_ns)) * dt_ns)
        kinds = tuple(k for k in periods if due[k] <= sim.t_ns)
        if not kinds:
            sim.step(1)
            continue
        for k in kinds:
            count[k] += 1
        hand = pl.hand
        snaps.append((kinds, EPOCH_NS + sim.t_ns, pl.bellow_heights(), pl.p_gauge_pa,
                      hand.target_xy_m if hand.grip else None, hand.target_tilt_rad,
                      sim.nuisance_values()))
        if 'cam' in kinds:
            yield count['cam'] - 1, snaps
            snaps = []


def simulate_states(spec: GenerateSpec, every: int = 1,
                    nuisance_params: NuisanceParams | None = None
                    ) -> Iterator[tuple[int, SimState]]:
    """The plant's state at every ``every``-th camera frame of ``spec``'s run: (frame index,
    state with its nuisances), as :func:`generate` renders them."""
    from .plant import PlantParams, build_state
    params = PlantParams()
    for idx, snaps in _simulate(spec, nuisance_params):
        if idx % every:
            continue
        _, t_ns, hs, p_g, hand_xy, hand_tilt, nu = snaps[-1]
        yield idx, with_nuisance(build_state(params, hs, p_g, t_ns, hand_xy, hand_tilt), nu)


def generate(out: str | Path, spec: GenerateSpec,
             renderer_factory: Callable[[int], Any] = default_renderer,
             workers: int | None = None, progress: bool = True,
             nuisance_params: NuisanceParams | None = None) -> dict[str, Any]:
    """Write the data set of ``spec`` to a new bag at ``out``.

    Args:
        out: bag directory to create (must not exist).
        spec: what to generate.
        renderer_factory: ``factory(seed)`` -> an object with ``render(state, rng, encoding)``
            and ``camera_info()`` (default: the simulated fisheye camera).
        workers: rendering processes (0: render in this process; default: the CPU count, at
            most 4).
        progress: a tqdm bar on stderr.
        nuisance_params: strengths of the rig's nuisances (default: the model's own); which
            of them are on is ``spec.nuisances``.

    Returns:
        A summary: counts per topic, seconds, frames/s, the ToF status counts.

    Raises:
        GenerateError: bad arguments. BagError: the output exists or cannot be written.
    """
    from tqdm import tqdm
    spec.validate()
    if spec.lid_layout != DEFAULT_LID_LAYOUT:
        if renderer_factory is not default_renderer:
            raise GenerateError(f'a lid layout other than the default ({DEFAULT_LID_LAYOUT}) '
                                'needs the simulated camera')
        renderer_factory = partial(renderer_with, {'lid_layout': spec.lid_layout})
    out = Path(out)
    if out.exists():
        raise GenerateError(f'{out} exists already, not overwriting')
    if workers is None:
        workers = min(4, os.cpu_count() or 1)
    t_start = time.perf_counter()
    counts = {t: 0 for t in TOPICS}
    status: dict[int, int] = {}
    pool = None
    if workers > 0:
        # spawn, not fork: a forked child inherits OpenCV's (and DDS's) threads' locks in
        # whatever state they were, and cv2.setNumThreads in it can hang for ever (seen in the
        # test process, which has rclpy and OpenCV threads running)
        pool = mp.get_context('spawn').Pool(workers, _init_worker,
                                            (renderer_factory, spec, True))
    else:
        _init_worker(renderer_factory, spec)
    window: deque[Any] = deque()
    bar = tqdm(total=spec.frames, unit='frame', desc='generate', disable=not progress,
               dynamic_ncols=True, file=sys.stderr)
    try:
        with BagWriter(out, storage=spec.storage) as bag:
            for topic, typ in TOPICS.items():
                bag.add_topic(topic, typ)

            def flush_one() -> None:
                job = window.popleft()
                msgs, st_counts = job.get() if pool is not None else job
                for topic, t_ns, data in msgs:
                    bag.write(topic, t_ns, data)
                    counts[topic] += 1
                for k, v in st_counts.items():
                    status[k] = status.get(k, 0) + v
                bar.update(1)

            for idx, snaps in _simulate(spec, nuisance_params):
                if pool is not None:
                    window.append(pool.apply_async(_frame_job, (idx, snaps)))
                else:
                    window.append(_frame_job(idx, snaps))
                while len(window) > 3 * max(workers, 1) + 2:
                    flush_one()
            while window:
                flush_one()
    except BaseException:
        if pool is not None:
            pool.terminate()
            pool.join()
            pool = None
        raise
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    elapsed = time.perf_counter() - t_start
    sim_probe = _simulation(spec, nuisance_params)
    meta = {'generator': 'inflasense generate', **asdict(spec),
            'nuisances': describe(parse_nuisances(spec.nuisances)), 'state_label': STATE_LABEL,
            'nuisance_strengths': {k: v for k, v in asdict(sim_probe.nuisance.p).items()
                                   if k != 'enabled'},
            'camera_mount_yaw_rad': _mount_yaw(renderer_factory),
            'start_ns': EPOCH_NS, 'end_ns': EPOCH_NS + int(round(spec.duration_s * 1e9)),
            **sim_probe.scenario.metadata()}
    if 'undisturbed_until_s' in meta:
        meta['undisturbed_until_ns'] = EPOCH_NS + int(meta['undisturbed_until_s'] * 1e9)
    if spec.fault:
        meta['fault_at_ns'] = EPOCH_NS + int(round(spec.fault_at_s * 1e9))
    (out / META_FILE).write_text(json.dumps(meta, indent=2) + '\n')
    lid_pattern(spec.lid_layout, _pattern_seed(renderer_factory)).save(out / LID_PATTERN_FILE)
    return {'path': str(out), 'counts': counts, 'seconds': elapsed,
            'frames_per_s': spec.frames / elapsed if elapsed > 0 else float('inf'),
            'tof_status_counts': dict(sorted(status.items())),
            'workers': workers, 'meta': meta}


def _renderer_keyword(factory: Callable[[int], Any], name: str, default: Any) -> Any:
    """The keyword ``name`` of the renderers ``factory`` makes: ``default`` for the default
    renderer, the value in a ``functools.partial`` over a keyword dict (as ``inflasense
    ablation`` builds; ``default`` when it has none); None when it cannot be known."""
    if factory is default_renderer:
        return default
    args = getattr(factory, 'args', ())
    if args and isinstance(args[0], dict):
        return args[0].get(name, default)
    return None


def _pattern_seed(factory: Callable[[int], Any]) -> int:
    """The pattern seed of the renderers ``factory`` makes (the default one when unknown)."""
    seed = _renderer_keyword(factory, 'pattern_seed', PATTERN_SEED)
    return PATTERN_SEED if seed is None else int(seed)


def _mount_yaw(factory: Callable[[int], Any]) -> float | None:
    """The camera's turn in its seat in the renderers ``factory`` makes; None when it cannot be
    known."""
    from .camera_model import MOUNT_YAW_RAD
    yaw = _renderer_keyword(factory, 'mount_yaw_rad', MOUNT_YAW_RAD)
    return None if yaw is None else float(yaw)


def made_by_this_simulator(bag: str | Path, lid_layout: str = DEFAULT_LID_LAYOUT) -> bool:
    """Whether ``bag``'s ``generate.json`` says it was generated with this state layout, these
    nuisance strengths, this camera turn and the lid painted as ``lid_layout``, and the bag
    holds every topic generate writes now (/mocap/shape, say, which older data sets lack):
    scripts reuse such a bag instead of generating it again."""
    try:
        meta = json.loads((Path(bag) / META_FILE).read_text())
    except (OSError, ValueError):
        return False
    strengths = {k: v for k, v in asdict(NuisanceParams()).items() if k != 'enabled'}
    from .camera_model import MOUNT_YAW_RAD
    if not (meta.get('state_label') == STATE_LABEL
            and meta.get('nuisance_strengths') == json.loads(json.dumps(strengths))
            and meta.get('camera_mount_yaw_rad') == MOUNT_YAW_RAD
            and meta.get('lid_layout', 'paper') == lid_layout):
        return False
    try:
        with BagReader(bag) as reader:
            topics = reader.topics
    except BagError:
        return False
    return all(topics.get(t, ('', 0))[0] == typ for t, typ in TOPICS.items())


__all__ = ['EPOCH_NS', 'META_FILE', 'TOPICS', 'GenerateError', 'GenerateSpec',
           'camera_info_msg', 'default_renderer', 'frame_rng', 'generate',
           'made_by_this_simulator', 'renderer_with', 'simulate_states']
