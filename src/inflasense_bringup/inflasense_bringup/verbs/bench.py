"""Benchmarks: features, prediction, training, search, rendering, recording, the node graph.

Prints a table of figures against the targets of the project and writes them as JSON with
``--json FILE``. Sections run in order; ``--only`` picks some. The graph section streams
640x480 images at ``--fps`` through real features_node and estimator_node processes and reports
fps, dropped frames and latency (image stamp -> estimate receipt); ``graph_lid`` the same at
``--lid-fps`` with estimator_node fitting the lid (its default ``lid_fit_period_s``).
``sim_graph`` runs the whole sim profile in real time (the camera rate it keeps); ``lockstep``
runs it in lockstep for ``--lockstep-seconds`` of sim time (the real-time factor it reaches).
The long ones are opt-in: ``--search`` (full 5-fold grid search over S = 1..4, minutes) and
``--soak S`` (the live sim graph for S seconds, every image followed to its estimate, memory
per node).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from inflasense_analysis.targets import SPEED_TARGETS

from ..argtypes import non_negative, positive

#: this command, as the benchmarks start it in their child processes
CLI = (sys.executable, '-m', 'inflasense_bringup.cli')

SECTIONS = ('features', 'predict', 'train', 'render', 'plant', 'record', 'graph', 'graph_lid',
            'sim_graph', 'lockstep')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--json', metavar='FILE', help='write the figures as JSON')
    parser.add_argument('--only', nargs='+', choices=SECTIONS + ('search', 'soak'),
                        metavar='SECTION', help=f'run only these sections ({", ".join(SECTIONS)}, '
                        'search, soak)')
    parser.add_argument('--model', metavar='MODEL',
                        help='model for predict/graph (default: trained on a small generated set)')
    parser.add_argument('--bag', metavar='BAG', help='training bag for train/search '
                        '(default: a synthetic 9000-sample data set)')
    parser.add_argument('--fps', type=positive, default=100.0, help='graph image rate (100)')
    parser.add_argument('--graph-bag', metavar='BAG',
                        help='camera bag the graph section plays (default: 200 frames that '
                        '`inflasense generate` writes at 100 Hz)')
    parser.add_argument('--lid-fps', type=positive, default=50.0,
                        help='graph_lid image rate (50, the sim camera\'s)')
    parser.add_argument('--graph-seconds', type=positive, default=20.0,
                        help='graph measurement time (20 s)')
    parser.add_argument('--record-seconds', type=positive, default=10.0,
                        help='record benchmark length (10 s; the target is stated for 60 s)')
    parser.add_argument('--sim-seconds', type=positive, default=30.0,
                        help='live sim graph check length, in real time (30 s)')
    parser.add_argument('--settle-seconds', type=non_negative, metavar='S',
                        help='time the live sim graph runs before it is measured (15 for '
                        'sim_graph, 20 for --soak)')
    parser.add_argument('--lockstep-seconds', type=positive, default=20.0,
                        help='sim seconds of the lockstep sim graph run (20), camera at 50 Hz')
    parser.add_argument('--sim-camera-fps', type=positive, default=100.0,
                        help='camera rate asked of the live sim graph (100: what the ELP gives); '
                        'the figure is the rate it keeps')
    parser.add_argument('--search', action='store_true', help='also time the full grid search')
    parser.add_argument('--soak', type=positive, metavar='S',
                        help='also run the live sim graph for S seconds (memory, losses)')


def _say(text: str) -> None:
    print(f'[bench] {text}', file=sys.stderr, flush=True)


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, float):
        return 'nan' if math.isnan(v) else f'{v:.3g}' if abs(v) < 100 else f'{v:.0f}'
    return str(v)


def _once(given: Path | None, what: str, make: Callable[[], Path]) -> Callable[[], Path]:
    """A getter of ``given``, or of what ``make`` makes (saying ``what``) on its first call."""
    made = [given] if given is not None else []

    def get() -> Path:
        if not made:
            _say(what)
            made.append(make())
        return made[0]
    return get


def run_sections(args: argparse.Namespace) -> dict[str, Any]:
    from inflasense_analysis.benchmark import (
        BenchError,
        graph_benchmark,
        lockstep_benchmark,
        make_image_bag,
        make_model,
        soak_benchmark,
        temp_workdir,
    )
    wanted = list(args.only) if args.only else list(SECTIONS)
    if not args.only:
        if args.search:
            wanted.append('search')
        if args.soak:
            wanted.append('soak')
    from inflasense_analysis.features_benchmark import machine_probe_ms
    res: dict[str, Any] = {'sections': {}, 'machine': _machine()}
    res['machine']['probe_ms_start'] = machine_probe_ms()
    res['machine']['probe_2core_ms_start'] = machine_probe_ms(parallel=2)
    work = temp_workdir()
    need_model = _once(Path(args.model) if args.model else None,
                       'training a model on a small generated data set (1000 frames)',
                       lambda: make_model(CLI, Path(work.name)))
    need_images = _once(Path(args.graph_bag) if args.graph_bag else None,
                        'generating the camera bag to play (200 frames at 100 Hz)',
                        lambda: make_image_bag(CLI, Path(work.name)))

    # --settle-seconds when given; else each section's own settling time
    settle = {} if args.settle_seconds is None else {'settle_s': args.settle_seconds}
    for sec in wanted:
        _say(f'--- {sec}')
        t0 = time.perf_counter()
        try:
            if sec == 'features':
                from inflasense_analysis.features_benchmark import features_benchmark
                out = features_benchmark()
            elif sec == 'predict':
                from inflasense_analysis.estimator_benchmark import predict_benchmark
                out = predict_benchmark(need_model() if args.model or 'graph' in wanted
                                        else None)
            elif sec == 'train':
                from inflasense_analysis.estimator_benchmark import train_benchmark
                out = train_benchmark(args.bag)
            elif sec == 'search':
                from inflasense_analysis.estimator_benchmark import search_benchmark
                out = search_benchmark(args.bag)
            elif sec == 'render':
                from inflasense_sim.camera_model import render_benchmark
                out = render_benchmark()
            elif sec == 'plant':
                from inflasense_sim.plant import plant_benchmark
                out = plant_benchmark()
            elif sec == 'record':
                from inflasense_analysis.bench_record import record_benchmark
                out = record_benchmark(CLI, duration_s=args.record_seconds)
            elif sec in ('graph', 'graph_lid'):
                from inflasense_sim.dataset import LID_PATTERN_FILE
                images = need_images()
                lid = None
                if sec == 'graph_lid':
                    lid = images / LID_PATTERN_FILE
                    if not lid.is_file():
                        raise BenchError(f'{images}: no {LID_PATTERN_FILE} beside the images '
                                         '(inflasense generate writes it)')
                out = graph_benchmark(need_model(), images,
                                      fps=args.fps if lid is None else args.lid_fps,
                                      seconds=args.graph_seconds, lid_pattern=lid,
                                      progress=_say)
            elif sec == 'sim_graph':
                out = soak_benchmark(CLI, args.sim_seconds, model=need_model(),
                                     settle_s=settle.get('settle_s', 15.0), sample_s=5.0,
                                     progress=_say, params=[
                                         f'camera_node.framerate:={args.sim_camera_fps:g}'])
            elif sec == 'lockstep':
                out = lockstep_benchmark(CLI, args.lockstep_seconds, model=need_model(),
                                         progress=_say)
            elif sec == 'soak':
                out = soak_benchmark(CLI, args.soak, model=need_model(), **settle,
                                     progress=_say)
            else:  # pragma: no cover - argparse restricts the names
                raise ValueError(sec)
        except Exception as exc:  # a failed section is reported, the others still run
            out = {'error': f'{type(exc).__name__}: {exc}'}
        out['section_s'] = round(time.perf_counter() - t0, 1)
        res['sections'][sec] = out
    work.cleanup()
    res['machine']['probe_ms_end'] = machine_probe_ms()
    res['machine']['probe_2core_ms_end'] = machine_probe_ms(parallel=2)
    res.update(_headline(res['sections']))
    return res


def _machine() -> dict[str, Any]:
    import os
    import platform
    return {'cpus': os.cpu_count(), 'python': platform.python_version(),
            'platform': platform.platform()}


def _headline(s: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The headline keys of the bench JSON (features, graph latency, sim rate ...), from the
    sections' figures."""
    out: dict[str, Any] = {}
    f = s.get('features', {})
    if 'features_ms' in f:
        out['features_ms'] = f['features_ms']
    if 'two_thread_ms' in f:
        out['features_two_thread_ms'] = f['two_thread_ms']
    # the speed reference: plain OpenCV filters pooled with cv2.resize INTER_AREA; the exact
    # pooling reference (the contract's definition, bit-identical to ours) is reported beside it
    if 'inter_area_ms' in f:
        out['reference_ms'] = f['inter_area_ms']
        out['reference_max_diff'] = f.get('inter_area_max_diff')
    if 'reference_ms' in f:
        out['exact_reference_ms'] = f['reference_ms']
    if 'equal_to_reference' in f:
        out['features_equal'] = f['equal_to_reference']
    if 'adaptive_path' in f:
        out['features_adaptive_path'] = f['adaptive_path']
    if 'predict_xyz_ms' in s.get('predict', {}):
        out['predict_ms'] = s['predict']['predict_xyz_ms']
    if 'train_s' in s.get('train', {}):
        out['train_s'] = s['train']['train_s']
    if 'search_s' in s.get('search', {}):
        out['search_s'] = s['search']['search_s']
    g = s.get('graph', {})
    if 'fps' in g:
        out['graph'] = {k: g[k] for k in ('fps', 'dropped', 'latency_ms', 'sent', 'estimated')}
    if 'ms_mean' in s.get('render', {}):
        out['render_ms'] = s['render']['ms_mean']
    return out


def print_table(res: dict[str, Any]) -> None:
    m = res.get('machine', {})
    if 'probe_ms_start' in m:
        # one fixed job timed before and after: tells a slow figure from a slow machine
        nan = float('nan')
        print(f'machine probe (57x57 float Gaussian, 1 thread): '
              f'{m["probe_ms_start"]:.2f} ms before, {m.get("probe_ms_end", nan):.2f} ms '
              f'after; on both cores at once {m.get("probe_2core_ms_start", nan):.2f} / '
              f'{m.get("probe_2core_ms_end", nan):.2f} ms')
    print(f'{"figure":34} {"value":>10}  {"target":>8}  ok')
    for row in SPEED_TARGETS:
        v = row.value(res)
        if row.console is None or v is None:
            continue
        mark = '' if row.ok is None else ('yes' if row.ok(v) else 'NO')
        print(f'{row.console:34} {_fmt(v):>10}  {row.target:>8}  {mark}')
    for sec, out in res['sections'].items():
        if 'error' in out:
            print(f'{sec}: error: {out["error"]}')
    soak = res['sections'].get('soak')
    if soak and 'rss_mb' in soak:
        print(f'soak {soak["seconds"]:.0f} s: images {soak["images"]}, features missing '
              f'{soak["features_missing"]}, estimates missing {soak["estimates_missing"]}')
        for n, m in soak['rss_mb'].items():
            print(f'  {n:22} RSS {m["start"]:7.1f} -> {m["end"]:7.1f} MB '
                  f'(growth {m["growth"]:+.2f} MB)')


def main(args: argparse.Namespace) -> int:
    res = run_sections(args)
    print_table(res)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=float) + '\n')
        print(f'wrote {args.json}')
    return 1 if any('error' in o for o in res['sections'].values()) else 0
