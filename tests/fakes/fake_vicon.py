"""A scripted Vicon for the stand-in ``motioncapture`` and ``pyvicon_datastream`` modules.

The scenario is a JSON file (path in ``INFLASENSE_FAKE_VICON``) that a test rewrites to change
the world: ``up`` (server reachable), ``stall`` (stream stopped), ``rate_hz``, ``bodies``
{subject: [x_mm, y_mm, z_mm, qx, qy, qz, qw]} as the Vicon reports them (mm), ``occluded``
[subjects], ``latency_s`` (what GetLatencyTotal reports).

:func:`ring_bodies` scripts the actuator's fabric layers as a lab tracks them: one subject per
ring (and the lid), stacked along the world's z, for mocap_node's ``shape_subjects``.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

from .rig import child_env, write_json


class Scenario:
    def __init__(self) -> None:
        self.path = os.environ['INFLASENSE_FAKE_VICON']
        self._mtime = -1.0
        self.data: dict[str, Any] = {}
        self.refresh()

    def refresh(self) -> dict[str, Any]:
        try:
            m = os.stat(self.path).st_mtime_ns
        except FileNotFoundError:
            return self.data
        if m != self._mtime:
            try:
                self.data = json.loads(Path(self.path).read_text())
                self._mtime = m
            except ValueError:
                pass            # caught mid-write: keep the old scenario
        return self.data

    def wait_until_up(self) -> None:
        while not self.refresh().get('up', True):
            time.sleep(0.02)

    def next_frame(self) -> dict[str, Any]:
        """Block for one frame period (and while the stream is stalled or down)."""
        d = self.refresh()
        time.sleep(1.0 / float(d.get('rate_hz', 200.0)))
        while d.get('stall') or not d.get('up', True):
            time.sleep(0.02)
            d = self.refresh()
        return d


#: the subjects of the fabric layers, base up, lid last (mocap_node's ``shape_subjects``)
RING_SUBJECTS = ('ring1', 'ring2', 'ring3', 'lid')


def ring_bodies(base_mm: tuple[float, float, float] = (400.0, -90.0, 1160.0),
                pitch_mm: float = 15.0, lean_mm: float = 1.5,
                names: tuple[str, ...] = RING_SUBJECTS) -> dict[str, list[float]]:
    """Bodies {subject: [x_mm, y_mm, z_mm, qx, qy, qz, qw]} of a stack of layers: layer i at
    ``base_mm`` + (i + 1) ``pitch_mm`` up, leaning ``lean_mm`` a layer along x, each turned
    about z by 2 deg more than the one below it (so a test can tell them apart)."""
    out = {}
    for i, name in enumerate(names):
        half = math.radians(2.0 * (i + 1)) / 2
        out[name] = [base_mm[0] + lean_mm * (i + 1), base_mm[1],
                     base_mm[2] + pitch_mm * (i + 1), 0.0, 0.0, math.sin(half), math.cos(half)]
    return out


def write_scenario(path: Path, **data: Any) -> None:
    """Atomically replace the scenario file."""
    write_json(path, **data)


def worker_env(path: Path) -> dict[str, str]:
    """Environment of a process whose Vicon client libraries serve scenario ``path``."""
    return child_env(INFLASENSE_FAKE_VICON=str(path))
