"""Motion-capture backends: where mocap_node's ground truth comes from.

Every backend implements :class:`MocapBackend`; none takes a Node or logs through ROS. Poses are
returned in the mocap system's own world frame, in metres; mocap_node applies the static
transform into ``inflasense_base``.
"""
from __future__ import annotations

from typing import NamedTuple, Protocol

from inflasense_common.backend import BackendRegistry

#: backend name -> 'module:Class' (imported only when chosen); ``sim`` and other plugins
#: register under the entry-point group ``inflasense.backends.mocap``
BACKENDS = BackendRegistry('mocap', {
    'vicon': 'inflasense_mocap_bridge.backends.vicon:ViconMocap',
})


#: one pose: position (m), orientation (x, y, z, w)
Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]


class MocapSample(NamedTuple):
    """One frame of one subject: position (m), orientation (x, y, z, w), capture time (ns).

    ``shape``: the poses of the actuator's fabric layers in the same frame and frame of
    reference, base up, lid last (an occluded layer's pose NaN), or None when the backend tracks
    no layers.
    """

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    stamp_ns: int
    occluded: bool = False
    frame_number: int = 0
    shape: tuple[Pose, ...] | None = None


class MocapBackend(Protocol):
    def open(self) -> None: ...

    def read(self, timeout_s: float) -> MocapSample | None:
        """The next frame, or None if none arrived within ``timeout_s``."""

    def close(self) -> None: ...

    def status(self) -> dict[str, object]: ...
