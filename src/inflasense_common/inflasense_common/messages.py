"""Builders of the contract's standard messages from plain values (SI units, ns stamps).

Shared by the nodes that publish the same message type (mocap_node's and sim_node's poses), so
each message is filled in one place; the image quality of /estimate/quality is built and read
here too, so its publisher (estimator_node) and its readers (elongation_ctrl_node, the replay)
agree on one layout.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseStamped

from .stamps import fill_stamp


def pose_stamped(t_ns: int, frame_id: str, position: Sequence[float],
                 orientation: Sequence[float]) -> Any:
    """geometry_msgs/PoseStamped from plain values (position m, orientation x, y, z, w)."""
    msg = PoseStamped()
    fill_stamp(msg.header.stamp, t_ns)
    msg.header.frame_id = frame_id
    fill_pose(msg.pose, position, orientation)
    return msg


def fill_pose(pose: Any, position: Sequence[float], orientation: Sequence[float]) -> Any:
    """Set a geometry_msgs/Pose from plain values (position m, orientation x, y, z, w)."""
    p, q = pose.position, pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    q.x, q.y, q.z, q.w = (float(v) for v in orientation)
    return pose


def pose_array(header: Any | None,
               poses: Iterable[tuple[Sequence[float], Sequence[float]]]) -> Any:
    """geometry_msgs/PoseArray of (position, orientation) pairs (/mocap/shape, /estimate/shape:
    the layers base up, the lid last), with ``header`` (None: an empty one to fill)."""
    msg = PoseArray()
    if header is not None:
        msg.header = header
    msg.poses = [fill_pose(Pose(), p, q) for p, q in poses]
    return msg


#: the DiagnosticStatus of /estimate/quality (an estimator in a namespace prefixes it)
QUALITY_STATUS = 'estimator_node: image quality'


def quality_array(header: Any, score: float, threshold: float, flagged: bool,
                  disagreement: tuple[float, float] | None = None) -> Any:
    """/estimate/quality of one image: a DiagnosticArray with ``header`` (the image's) and one
    status, OK or WARN when ``flagged``, with the values ``score``, ``threshold``, ``flagged``
    and, given ``disagreement`` = (value, threshold), ``disagreement`` and
    ``disagreement_threshold``."""
    st = DiagnosticStatus(level=DiagnosticStatus.WARN if flagged else DiagnosticStatus.OK,
                          name=QUALITY_STATUS,
                          message='out of distribution' if flagged else 'in distribution')
    st.values = [KeyValue(key='score', value=f'{score:.6g}'),
                 KeyValue(key='threshold', value=f'{threshold:.6g}'),
                 KeyValue(key='flagged', value='true' if flagged else 'false')]
    if disagreement is not None:
        st.values += [KeyValue(key='disagreement', value=f'{disagreement[0]:.6g}'),
                      KeyValue(key='disagreement_threshold', value=f'{disagreement[1]:.6g}')]
    out = DiagnosticArray()
    out.header = header
    out.status = [st]
    return out


def _above(values: dict[str, str], key: str, limit_key: str) -> bool:
    try:
        return float(values[key]) > float(values[limit_key])
    except (KeyError, ValueError):
        return False


def read_quality(msg: Any) -> tuple[bool, str, str, str] | None:
    """(flagged, score text, threshold text, why) of a /estimate/quality DiagnosticArray ('' for
    a value it lacks; flagged when WARN or worse or ``flagged: true``; ``why``, for a flagged
    image, names the figures above their thresholds, e.g. ``score 30.1 > 21.3``, or else gives
    the score and its threshold as they are; '' for an image not flagged), None without the
    status."""
    for st in msg.status:
        if st.name == QUALITY_STATUS or st.name.endswith('/' + QUALITY_STATUS):
            values = {kv.key: kv.value for kv in st.values}
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            flagged = (level >= DiagnosticStatus.WARN[0]
                       or values.get('flagged', '').lower() == 'true')
            score, threshold = values.get('score', ''), values.get('threshold', '')
            return flagged, score, threshold, _why(values) if flagged else ''
    return None


def _why(values: dict[str, str]) -> str:
    """What flagged an image, from its quality values (see :func:`read_quality`)."""
    why = []
    if _above(values, 'score', 'threshold'):
        why.append(f'score {values["score"]} > {values["threshold"]}')
    if _above(values, 'disagreement', 'disagreement_threshold'):
        why.append(f'SVRs and shape head apart {values["disagreement"]} > '
                   f'{values["disagreement_threshold"]}')
    if not why and values.get('score'):          # a NaN score, say: show what there is
        why.append(f'score {values["score"]}, threshold {values.get("threshold", "")}')
    return ', '.join(why)
