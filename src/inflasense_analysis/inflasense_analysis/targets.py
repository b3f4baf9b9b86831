"""The project's speed targets: one table for `inflasense bench`'s console and docs/results.md.

Each row reads one figure out of the benchmark result (the dict `inflasense bench --json` writes)
and states its target. A label of None leaves the row out of that output: the console shows
some diagnostic figures the results file does not, and the soak rows are printed separately by
the bench.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple


def _graph_pose_rate(b: dict, section: str = 'graph') -> float | None:
    """Poses per second of a graph benchmark (images sent per second x the share with a pose);
    None for a model without the shape head."""
    fps, sent, poses = (_get(b, 'sections', section, k) for k in ('fps', 'sent', 'poses'))
    if not (fps and sent and poses):
        return None
    return fps * poses / sent


def _get(d: Any, *keys: str) -> Any:
    """``d[k0][k1]...``, or None where a level is missing."""
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _speed_up(b: dict[str, Any]) -> float | None:
    if b.get('features_ms') and b.get('reference_ms'):
        return b['reference_ms'] / b['features_ms']
    return None


def _largest_growth(b: dict[str, Any]) -> float | None:
    rss = _get(b, 'sections', 'soak', 'rss_mb') or {}
    return max((m['growth'] for m in rss.values()), default=None)


class SpeedTarget(NamedTuple):
    """One benchmark figure and its target."""

    console: str | None                  # label in `inflasense bench`'s table
    label: str | None                    # label in docs/results.md
    get: Callable[[dict[str, Any]], Any]
    target: str                          # the target as text ('' for none)
    ok: Callable[[Any], bool] | None     # whether a value meets it (None: no target)

    def value(self, bench: dict[str, Any]) -> Any:
        """The figure in ``bench``, or None where the section did not run or lacks it."""
        try:
            return self.get(bench)
        except (KeyError, TypeError, ZeroDivisionError, AttributeError):
            return None


SPEED_TARGETS: list[SpeedTarget] = [
    SpeedTarget('features (ms/frame, 1 core)', 'features, 640x480, one thread (ms)',
                lambda b: b.get('features_ms'), '<= 5', lambda v: v <= 5),
    SpeedTarget('features, 2 threads (node default)',
                'features, two threads, features_node default (ms)',
                lambda b: b.get('features_two_thread_ms'), '', None),
    SpeedTarget('reference, INTER_AREA (ms/frame)',
                'plain OpenCV reference pooled with INTER_AREA (ms)',
                lambda b: b.get('reference_ms'), '', None),
    SpeedTarget('exact-pooling reference (ms/frame)', None,
                lambda b: b.get('exact_reference_ms'), '', None),
    SpeedTarget('features speed-up', 'speed-up over that reference', _speed_up, '>= 2.5',
                lambda v: v >= 2.5),
    SpeedTarget('features equal to exact reference',
                'features equal to the exact-pooling reference',
                lambda b: b.get('features_equal'), 'yes', lambda v: v is True),
    SpeedTarget('A (adaptive threshold) by', None,
                lambda b: b.get('features_adaptive_path'), '', None),
    SpeedTarget('INTER_AREA reference max diff', None,
                lambda b: b.get('reference_max_diff'), '', None),
    SpeedTarget('3-axis prediction (ms)', '3-axis prediction (ms)',
                lambda b: b.get('predict_ms'), '<= 0.5', lambda v: v <= 0.5),
    SpeedTarget('training 9000 samples (s)', 'training, 9000 samples (s)',
                lambda b: b.get('train_s'), '<= 15', lambda v: v <= 15),
    SpeedTarget('full search S=1..4 (s)', 'full 5-fold search, S = 1..4 (s)',
                lambda b: b.get('search_s'), '<= 600', lambda v: v <= 600),
    SpeedTarget('render (ms/frame)', 'render, 640x480 (ms)',
                lambda b: b.get('render_ms'), '<= 10', lambda v: v <= 10),
    SpeedTarget('plant real-time factor (1 kHz)', 'plant real-time factor at 1 kHz, one core',
                lambda b: _get(b, 'sections', 'plant', 'real_time_factor'), '> 1',
                lambda v: v > 1),
    SpeedTarget('graph fps', 'graph: images per second (features + estimator processes)',
                lambda b: _get(b, 'graph', 'fps'), '100', lambda v: v >= 99),
    SpeedTarget('graph dropped', 'graph: images without an estimate',
                lambda b: _get(b, 'graph', 'dropped'), '0', lambda v: v == 0),
    SpeedTarget('graph poses per second', 'graph: /estimate/pose (shape head, intervals, guard) '
                'per second', lambda b: _graph_pose_rate(b), '>= 40', lambda v: v >= 40),
    SpeedTarget('graph + lid fit poses per second', 'graph with the lid fit '
                '(estimator_node, 50 Hz images, a fit every 0.1 s): /estimate/pose per second',
                lambda b: _graph_pose_rate(b, 'graph_lid'), '>= 40', lambda v: v >= 40),
    SpeedTarget('graph + lid fit latency p50 (ms)', 'graph with the lid fit: latency p50 (ms)',
                lambda b: _get(b, 'sections', 'graph_lid', 'latency_ms', 'p50'), '', None),
    SpeedTarget('graph latency p50 (ms)', 'graph: latency image -> estimate p50 (ms)',
                lambda b: _get(b, 'graph', 'latency_ms', 'p50'), '<= 5', lambda v: v <= 5),
    SpeedTarget('graph latency p99 (ms)', 'graph: latency p99 (ms)',
                lambda b: _get(b, 'graph', 'latency_ms', 'p99'), '<= 15', lambda v: v <= 15),
    SpeedTarget('record lost', 'record 640x480 mono8 at 100 Hz + poses: messages lost',
                lambda b: _get(b, 'sections', 'record', 'lost_total'), '0', lambda v: v == 0),
    SpeedTarget('record write (MB/s)', 'record: write rate (MB/s)',
                lambda b: _get(b, 'sections', 'record', 'write_mb_per_s'), '', None),
    SpeedTarget('sim graph camera fps', 'live sim graph: camera images per second kept',
                lambda b: _get(b, 'sections', 'sim_graph', 'camera_fps'), '>= 50',
                lambda v: v >= 50),
    SpeedTarget('sim graph sim skips (real time)', 'live sim graph: sim_node skips (real time)',
                lambda b: _get(b, 'sections', 'sim_graph', 'sim_skips'), '0', lambda v: v == 0),
    SpeedTarget('sim graph estimates missing', 'live sim graph: images without an estimate',
                lambda b: _get(b, 'sections', 'sim_graph', 'estimates_missing'), '0',
                lambda v: v == 0),
    SpeedTarget('lockstep real-time factor (camera 50 Hz)',
                'lockstep sim graph, camera at 50 Hz: real-time factor',
                lambda b: _get(b, 'sections', 'lockstep', 'real_time_factor'), '>= 0.5',
                lambda v: v >= 0.5),
    SpeedTarget('lockstep estimates per sim second',
                'lockstep sim graph: estimates per second of sim time',
                lambda b: _get(b, 'sections', 'lockstep', 'estimates_per_sim_s'), '50',
                lambda v: abs(v - 50) < 0.01),
    SpeedTarget('lockstep frames without an estimate', 'lockstep sim graph: frames without '
                'an estimate', lambda b: _get(b, 'sections', 'lockstep',
                                              'estimates_missing_in_span'), '0',
                lambda v: v == 0),
    SpeedTarget(None, 'soak: images without features',
                lambda b: _get(b, 'sections', 'soak', 'features_missing'), '0',
                lambda v: v == 0),
    SpeedTarget(None, 'soak: images without an estimate',
                lambda b: _get(b, 'sections', 'soak', 'estimates_missing'), '0',
                lambda v: v == 0),
    SpeedTarget(None, 'soak: largest memory growth of a node (MB)', _largest_growth, '< 10',
                lambda v: v < 10),
]
