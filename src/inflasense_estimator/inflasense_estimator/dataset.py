"""Training data from bags: every camera image paired with the mocap position at its stamp
(and, when the bags hold /mocap/shape, with every layer's pose at its stamp).

An image is paired with the ground truth linearly interpolated at its header stamp between the
/mocap/pose samples around it; both neighbours must be within ``MAX_GAP_NS`` (10 ms) of the
image, otherwise the image is dropped and counted (an occlusion, the start or end of a bag).
Features are computed once per image for every grid size asked (a worker pool of processes,
each deserializing and filtering its own images), so a grid search over S reads the bag once.
"""
from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from inflasense_bag.bagio import BagReader, deserialize, require_topics
from inflasense_bag.series import read_series
from inflasense_common.errors import InflasenseError
from inflasense_common.images import image_to_array
from inflasense_common.stamps import to_ns
from inflasense_features.features import FEATURE_VERSION, extract_features_multi

IMAGE_TOPIC = '/camera/image_raw'
TRUTH_TOPIC = '/mocap/pose'
SHAPE_TOPIC = '/mocap/shape'
IMAGE_TYPE = 'sensor_msgs/msg/Image'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
MAX_GAP_NS = 10_000_000


class DatasetError(InflasenseError):
    """A bag that cannot give training or test data (the message lists what it has)."""


def read_truth(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth of a bag: (stamps int64 ns (n,), positions m (n, 3)), sorted by stamp."""
    truth = read_series(path, {TRUTH_TOPIC: lambda m: (m.pose.position.x, m.pose.position.y,
                                                       m.pose.position.z)},
                        required=[TRUTH_TOPIC])[TRUTH_TOPIC]
    return truth.t_ns, truth.values.reshape(-1, 3)


def _layer_values(msg) -> list[float]:
    """A PoseArray as [x, y, z (m), quaternion x, y, z, w] per pose."""
    out: list[float] = []
    for p in msg.poses:
        out += [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                p.orientation.z, p.orientation.w]
    return out


def read_shape(path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Every layer's ground truth in a bag: (stamps (n,), (n, 6 L) per layer x, y, z in mm and
    the rotation vector in deg), or None when the bag has no /mocap/shape."""
    from .shape import quat_to_rotvec_deg
    series = read_series(path, {SHAPE_TOPIC: _layer_values}).get(SHAPE_TOPIC)
    if series is None or len(series) == 0:
        return None
    t, v = series.t_ns, series.values
    if v.ndim != 2 or v.shape[1] == 0 or v.shape[1] % 7:
        raise DatasetError(f'{path}: {SHAPE_TOPIC} messages of varying or empty size')
    per = v.reshape(v.shape[0], -1, 7)
    # an occluded layer (a NaN pose) stays NaN: interpolate_truth leaves its stamps out
    rv = quat_to_rotvec_deg(per[:, :, 3:].reshape(-1, 4)).reshape(per.shape[0], -1, 3)
    return t, np.concatenate([per[:, :, :3] * 1000.0, rv], axis=2).reshape(per.shape[0], -1)


def interpolate_truth(t_truth: np.ndarray, p_truth: np.ndarray, t_query: np.ndarray,
                      max_gap_ns: int = MAX_GAP_NS) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth at ``t_query`` stamps by linear interpolation.

    Returns:
        (values (n, columns of p_truth) with NaN where unknown, mask (n,) of stamps whose
        neighbours before and after are both within ``max_gap_ns`` and finite).
    """
    t_query = np.asarray(t_query, dtype=np.int64)
    out = np.full((t_query.size, p_truth.shape[1] if p_truth.ndim == 2 else 3), np.nan)
    if t_truth.size == 0:
        return out, np.zeros(t_query.size, bool)
    hi = np.searchsorted(t_truth, t_query, side='left')     # first truth stamp >= query
    exact = (hi < t_truth.size) & (t_truth[np.minimum(hi, t_truth.size - 1)] == t_query)
    lo = np.clip(hi - 1, 0, t_truth.size - 1)
    hi_c = np.clip(hi, 0, t_truth.size - 1)
    lo = np.where(exact, hi_c, lo)
    ok = exact | ((hi > 0) & (hi < t_truth.size))
    ok &= (t_query - t_truth[lo] <= max_gap_ns) & (t_truth[hi_c] - t_query <= max_gap_ns)
    span = (t_truth[hi_c] - t_truth[lo]).astype(np.float64)
    w = np.where(span > 0, (t_query - t_truth[lo]) / np.where(span > 0, span, 1.0), 0.0)
    pos = p_truth[lo] + w[:, None] * (p_truth[hi_c] - p_truth[lo])
    ok &= np.isfinite(pos).all(axis=1)
    out[ok] = pos[ok]
    return out, ok


# -- features of a bag's images -----------------------------------------------------------------

def _features_of(job: tuple[bytes, tuple[int, ...]]) -> tuple[int, dict[int, np.ndarray] | str]:
    """Worker: CDR Image bytes -> (stamp ns, {S: features}) or (stamp, error text)."""
    data, sizes = job
    msg = deserialize(data, IMAGE_TYPE)
    t = to_ns(msg.header.stamp)
    try:
        return t, extract_features_multi(image_to_array(msg), sizes)
    except InflasenseError as exc:
        return t, str(exc)


def _worker_init() -> None:
    import cv2
    cv2.setNumThreads(1)   # one process per core already


def image_features(path: str | Path, sizes: Sequence[int] = (3,), workers: int = 2,
                   progress: bool = True) -> Iterator[tuple[int, dict[int, np.ndarray] | str]]:
    """(stamp ns, {S: features} or an error text) of every image of a bag, in bag order."""
    from tqdm import tqdm
    sizes = tuple(int(s) for s in sizes)
    with BagReader(path) as bag:
        require_topics(path, bag.topics, [IMAGE_TOPIC])
        total = bag.topics[IMAGE_TOPIC][1]
        jobs = ((m.data, sizes) for m in bag.messages([IMAGE_TOPIC]))
        bar = tqdm(total=total, desc=f'features {Path(path).name}', unit='img',
                   disable=not progress, file=sys.stderr, leave=False)
        try:
            if workers <= 1:
                _worker_init()
                for job in jobs:
                    yield _features_of(job)
                    bar.update()
            else:
                ctx = multiprocessing.get_context('spawn')
                with ctx.Pool(workers, initializer=_worker_init) as pool:
                    for res in pool.imap(_features_of, jobs, chunksize=8):
                        yield res
                        bar.update()
        finally:
            bar.close()


@dataclass
class Dataset:
    """Features and ground truth of the paired images of one or more bags."""

    bags: list[str]
    stamps_ns: np.ndarray                 # (n,) int64
    features: dict[int, np.ndarray]       # S -> (n, 6 S^2) float64
    y_mm: np.ndarray                      # (n, 3) ground truth in mm
    images: int = 0                       # images read
    dropped: int = 0                      # no ground truth within 10 ms
    rejected: int = 0                     # images the features refused
    per_bag: list[dict] = field(default_factory=list)
    #: (n, 6 L) every layer's x, y, z (mm) and rotation vector (deg), when all bags have them;
    #: NaN rows where a layer had no ground truth (the SVRs still take those images)
    shape: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.y_mm.shape[0])

    def summary(self) -> str:
        return (f'{self.n} pairs from {self.images} images of {len(self.bags)} bag(s) '
                f'({self.dropped} without ground truth within 10 ms, {self.rejected} bad images)')


CACHE_SIZES = (1, 2, 3, 4)


def _cache_file(cache_dir: Path, path: str) -> Path:
    """Cache file of a bag's features: keyed by its absolute path, its files' sizes and mtimes
    and the feature version, so a changed bag or feature definition never hits."""
    import hashlib

    bag = Path(path).resolve()
    files = sorted(bag.iterdir()) if bag.is_dir() else [bag]
    key = [str(bag), FEATURE_VERSION, *[(f.name, f.stat().st_size, f.stat().st_mtime_ns)
                                        for f in files if f.is_file()]]
    digest = hashlib.sha1(repr(key).encode()).hexdigest()[:16]
    return cache_dir / f'{bag.name}-{digest}.npz'


def _bag_features(path: str, sizes: Sequence[int], workers: int, progress: bool,
                  cache_dir: Path | None) -> tuple[np.ndarray, dict[int, np.ndarray], int]:
    """(image stamps, {S: features}, bad images) of one bag, from the cache when it holds it."""
    cached = None
    if cache_dir is not None:
        cached = _cache_file(cache_dir, path)
        if cached.is_file():
            with np.load(cached, allow_pickle=False) as z:
                if all(f'S{s}' in z.files for s in sizes):
                    return z['t'], {s: z[f'S{s}'] for s in sizes}, int(z['bad'])
        sizes = tuple(sorted(set(sizes) | set(CACHE_SIZES)))
    t_img, f_img, bad = [], {int(s): [] for s in sizes}, 0
    for t, res in image_features(path, sizes, workers, progress):
        if isinstance(res, str):
            bad += 1
            continue
        t_img.append(t)
        for s in f_img:
            f_img[s].append(res[s])
    feats = {s: np.asarray(v, dtype=np.float64).reshape(len(t_img), -1) for s, v in f_img.items()}
    t_arr = np.asarray(t_img, dtype=np.int64)
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix('.tmp')
        with open(tmp, 'wb') as fh:
            np.savez(fh, t=t_arr, bad=np.int64(bad), **{f'S{s}': v for s, v in feats.items()})
        tmp.replace(cached)
    return t_arr, feats, bad


def load_dataset(paths: Iterable[str | Path], sizes: Sequence[int] = (3,), workers: int = 2,
                 progress: bool = True, cache_dir: str | Path | None = None) -> Dataset:
    """Pair every image of ``paths`` with interpolated ground truth; features for ``sizes``.

    Args:
        cache_dir: keep each bag's features (for S = 1..4) there and reuse them on the next
            call (training and then searching on the same bags computes them once).

    Raises:
        MissingTopicError: a bag without images or ground truth (the message lists its topics).
        DatasetError: no image has ground truth (no pair at all).
    """
    paths = [str(p) for p in paths]
    stamps, feats, ys, shapes = [], {int(s): [] for s in sizes}, [], []
    with_shape = True
    ds = Dataset(paths, np.zeros(0, np.int64), {}, np.zeros((0, 3)))
    cache = None if cache_dir is None else Path(cache_dir)
    for path in paths:
        t_truth, p_truth = read_truth(path)
        t_arr, f_img, bad = _bag_features(path, tuple(feats), workers, progress, cache)
        pos, ok = interpolate_truth(t_truth, p_truth, t_arr)
        layers = read_shape(path) if with_shape else None
        if layers is None:
            with_shape = False
        else:
            lay, _ok_lay = interpolate_truth(layers[0], layers[1], t_arr)
            shapes.append(lay)
        n_img = int(t_arr.size) + bad
        ds.images += n_img
        ds.rejected += bad
        ds.dropped += int((~ok).sum())
        ds.per_bag.append({'bag': path, 'images': n_img, 'pairs': int(ok.sum()),
                           'dropped': int((~ok).sum()), 'rejected': bad})
        stamps.append(t_arr[ok])
        ys.append(pos[ok] * 1000.0)
        if with_shape:
            shapes[-1] = shapes[-1][ok]
        for s in feats:
            feats[s].append(f_img[s][ok])
    ds.stamps_ns = np.concatenate(stamps) if stamps else ds.stamps_ns
    ds.y_mm = np.concatenate(ys) if ys else ds.y_mm
    ds.features = {s: np.concatenate(v) for s, v in feats.items()}
    if with_shape and shapes and len({a.shape[1] for a in shapes}) == 1:
        ds.shape = np.concatenate(shapes)
    if ds.n == 0:
        raise DatasetError(f'no image of {", ".join(paths)} has ground truth within 10 ms '
                           f'({ds.images} images, {ds.dropped} without ground truth)')
    return ds
