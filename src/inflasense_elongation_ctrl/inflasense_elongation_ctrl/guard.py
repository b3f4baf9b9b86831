"""Whether the elongation loop may trust its camera feedback: tracking, holding, vented.

Pure library (no ROS). estimator_node publishes, for every image it estimates, the position
(/estimate/position), the pose with its covariance (/estimate/pose, covariance[14] the z
variance, m^2) and the image quality (/estimate/quality, WARN: the image is unlike the training
data), all three with the image's stamp. :class:`FrameJoin` puts the three of one image
together by that stamp; :class:`FeedbackGuard` decides, frame by frame, what the loop does:

``tracking``
    the feedback is trusted: the PI runs on it.
``holding``
    a frame was flagged, or its z standard deviation exceeds ``max_z_std_m``: the loop keeps
    the last trusted pressure setpoint, the integrator frozen, and does not feed the untrusted
    estimates to its filter (nothing chases them); with no trusted setpoint yet (a start on
    untrusted frames: the deflated actuator is where the estimate is least certain) it is open
    loop on the feedforward, as on a stale feedback. ``resume_frames`` trusted frames in a row
    end the hold.
``vented``
    the hold lasted ``hold_timeout_s`` (from its onset, whatever came between: a hold ends only
    by ``resume_frames`` trusted frames in a row): the loop commands the vent (0 Pa gauge) until
    the feedback has been trusted again for ``vent_resume_s``, or a new setpoint re-arms it.

A frame without a quality message or without a covariance is judged by what the estimator
publishes: from an estimator that publishes neither (no publisher on their topics), it is not a
flag; from one that does, a part that did not come (lost, or later than the wait for it) is not
trusted, since nothing then says the image was fine.

The setpoint is the user's command, honoured as far as untrusted feedback allows: a new setpoint
during a hold moves the held pressure to the feedforward of the new setpoint (open loop, the
integrator frozen). A new setpoint once vented (one that differs from the present one by more
than ``NEW_SETPOINT_M``) tries again once the vent has lasted ``hold_timeout_s``, so that the
actuator has deflated: a hold from then, open loop on the feedforward, which ends as every hold
does (``resume_frames`` trusted frames in a row, or the vent again ``hold_timeout_s`` later).
An actuator vented at rest, where the estimate is least certain, would otherwise stay vented
until the node restarts; a stream of ever new setpoints gets at most as long open loop as
vented.
"""
from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

from inflasense_common.errors import ConfigError

from .controller import ElongationController

#: a setpoint that differs from the present one by more than this (m) is a new one to a vented
#: loop (a repeated or jittering setpoint does not re-arm it)
NEW_SETPOINT_M = 0.0005


class GuardState(enum.Enum):
    """What the loop does with its feedback."""

    TRACKING = 'tracking'
    HOLDING = 'holding'
    VENTED = 'vented'


@dataclass(frozen=True)
class GuardParams:
    """Thresholds (m) and times (s) of :class:`FeedbackGuard`."""

    max_z_std_m: float = 0.003
    hold_timeout_s: float = 2.0
    resume_frames: int = 5
    vent_resume_s: float = 1.0

    def validate(self) -> None:
        """Raise ConfigError naming the first parameter out of range."""
        if not (math.isfinite(self.max_z_std_m) and self.max_z_std_m > 0):
            raise ConfigError(f"parameter 'max_z_std_m' must be > 0, got {self.max_z_std_m!r}")
        if not (math.isfinite(self.hold_timeout_s) and self.hold_timeout_s >= 0):
            raise ConfigError(
                f"parameter 'hold_timeout_s' must be >= 0, got {self.hold_timeout_s!r}")
        if self.resume_frames < 1:
            raise ConfigError(
                f"parameter 'resume_frames' must be >= 1, got {self.resume_frames!r}")
        if not (math.isfinite(self.vent_resume_s) and self.vent_resume_s >= 0):
            raise ConfigError(
                f"parameter 'vent_resume_s' must be >= 0, got {self.vent_resume_s!r}")


@dataclass(frozen=True)
class Quality:
    """The image quality of one frame: flagged out of distribution, and its figures (text, as
    the estimator published them; '' when absent); ``why``: the figures above their
    thresholds ('' when none is)."""

    flagged: bool
    score: str = ''
    threshold: str = ''
    why: str = ''


@dataclass(frozen=True)
class Frame:
    """One feedback frame: the estimate's z (m) and what came with it for the same image."""

    stamp_ns: int
    z_m: float
    quality: Quality | None = None       # None: no quality message for this image
    z_var_m2: float | None = None        # None: no covariance for this image
    #: the parts that were waited for and did not come (topic names)
    missing: tuple[str, ...] = ()


@dataclass(frozen=True)
class Change:
    """A change of the guard's state at ``t_s``, and why."""

    t_s: float
    old: GuardState
    new: GuardState
    reason: str


def judge(frame: Frame, max_z_std_m: float) -> tuple[bool, str]:
    """(trusted, why not) of one frame: flagged, or z std above ``max_z_std_m`` (a variance
    that is not a finite number >= 0 is not trusted either), or a part waited for that did
    not come. A part nobody publishes is not a flag."""
    if frame.missing:
        return False, f'no {" and ".join(frame.missing)} for this image'
    q = frame.quality
    if q is not None and q.flagged:
        figures = f' ({q.why})' if q.why else ''
        return False, f'image flagged out of distribution{figures}'
    var = frame.z_var_m2
    if var is not None:
        if not (math.isfinite(var) and var >= 0):
            return False, f'z variance {var!r} m^2 is not a variance'
        std = math.sqrt(var)
        if std > max_z_std_m:
            return False, f'z std {std * 1000:.2f} mm > {max_z_std_m * 1000:.2f} mm'
    return True, ''


class FeedbackGuard:
    """The tracking / holding / vented decision over a stream of judged frames.

    Feed every frame with :meth:`observe` (its image time, s), then call :meth:`update` at each
    control step (s, the same clock): the hold's timeout runs on the step time, so a feedback
    that stops altogether while holding still vents.
    """

    def __init__(self, params: GuardParams) -> None:
        params.validate()
        self.p = params
        self.state = GuardState.TRACKING
        self.reason = ''
        self.since_s: float | None = None        # when the present state began
        self.changes = 0
        self._hold_onset_s: float | None = None  # first untrusted frame of the hold
        self._good = 0                           # trusted frames in a row
        self._good_since_s: float | None = None  # first of them
        self._rearm = False                      # a new setpoint came while vented

    def _go(self, t_s: float, new: GuardState, reason: str) -> Change:
        self._rearm = False
        change = Change(t_s, self.state, new, reason)
        self.state, self.reason, self.since_s = new, reason, t_s
        self.changes += 1
        return change

    def new_setpoint(self) -> None:
        """A new elongation setpoint: once vented, :meth:`update` re-arms the loop when the vent
        has lasted ``hold_timeout_s`` (a hold from then: the loop tries the new setpoint open
        loop, and the hold's timeout runs again)."""
        if self.state is GuardState.VENTED:
            self._rearm = True

    def observe(self, t_s: float, trusted: bool, why: str = '') -> Change | None:
        """A frame of image time ``t_s``, trusted or not (``why``); the change it makes."""
        if not trusted:
            self._good, self._good_since_s = 0, None
            if self.state is GuardState.TRACKING:
                self._hold_onset_s = t_s
                return self._go(t_s, GuardState.HOLDING, why)
            if self.state is GuardState.HOLDING:
                self.reason = why          # vented: the reason stays the vent's
            return None
        self._good += 1
        if self._good_since_s is None:
            self._good_since_s = t_s
        if self.state is GuardState.HOLDING and self._good >= self.p.resume_frames:
            self._hold_onset_s = None
            return self._go(t_s, GuardState.TRACKING,
                            f'{self._good} trusted frames in a row')
        if (self.state is GuardState.VENTED and self._good >= self.p.resume_frames
                and t_s - self._good_since_s >= self.p.vent_resume_s):
            self._hold_onset_s = None
            return self._go(t_s, GuardState.TRACKING,
                            f'feedback trusted for {t_s - self._good_since_s:.2f} s')
        return None

    def update(self, t_s: float) -> Change | None:
        """The control step at ``t_s``: vents a hold that has lasted ``hold_timeout_s``, and
        re-arms a vent of that age that a new setpoint came to."""
        if (self.state is GuardState.HOLDING and self._hold_onset_s is not None
                and t_s - self._hold_onset_s >= self.p.hold_timeout_s):
            return self._go(t_s, GuardState.VENTED,
                            f'untrusted for {t_s - self._hold_onset_s:.2f} s ({self.reason})')
        if (self.state is GuardState.VENTED and self._rearm and self.since_s is not None
                and t_s - self.since_s >= self.p.hold_timeout_s):
            self._hold_onset_s = t_s
            self._good, self._good_since_s = 0, None
            return self._go(t_s, GuardState.HOLDING, 'new setpoint while vented')
        return None


class GuardedLoop:
    """An :class:`ElongationController` behind a :class:`FeedbackGuard` (None: unguarded, the
    controller alone): what elongation_ctrl_node runs, frame by frame and step by step.

    Trusted frames go to the controller's filter, untrusted ones nowhere; while holding the
    controller repeats its last trusted output (the feedforward of a setpoint that came since),
    vented it commands the vent, and back to tracking after a vent its reference restarts
    from the measured elongation.
    """

    def __init__(self, ctrl: ElongationController, guard: FeedbackGuard | None) -> None:
        self.ctrl = ctrl
        self.guard = guard
        #: image time of the newest frame with an estimate, trusted or not
        self.t_frame: float | None = None
        #: vented since the feedback was last trusted (the return to tracking restarts the
        #: reference from the measured elongation)
        self._vented = False

    def set_setpoint(self, z_m: float) -> bool:
        """A new elongation setpoint (m); refused (False) as
        :meth:`ElongationController.set_setpoint` refuses. One within ``NEW_SETPOINT_M`` of the
        present one is no news to the guard (a sequence that repeats its setpoint does not
        re-arm a vented loop)."""
        old = self.ctrl.z_setpoint
        if not self.ctrl.set_setpoint(z_m):
            return False
        if self.guard is not None and old is not None and abs(z_m - old) > NEW_SETPOINT_M:
            self.guard.new_setpoint()
        return True

    @property
    def state(self) -> GuardState:
        return GuardState.TRACKING if self.guard is None else self.guard.state

    def frame(self, t_s: float, frame: Frame) -> tuple[bool, Change | None]:
        """A feedback frame of image time ``t_s``: (taken by the filter, the guard's change).

        The guard's state follows the frames from the first elongation setpoint on: before
        it there is nothing to hold (a hold's timeout starts with the loop)."""
        if self.guard is None:
            return self.ctrl.feedback(t_s, frame.z_m), None
        trusted, why = judge(frame, self.guard.p.max_z_std_m)
        fed = trusted and self.ctrl.feedback(t_s, frame.z_m)
        if math.isfinite(frame.z_m):
            self.t_frame = t_s if self.t_frame is None else max(self.t_frame, t_s)
        if not math.isfinite(frame.z_m) or self.ctrl.z_setpoint is None:
            return fed, None     # no estimate (it ages into staleness), or no loop yet
        change = self.guard.observe(t_s, trusted, why)
        if change is not None and change.new is GuardState.TRACKING and self._vented:
            self.ctrl.restart()
            self._vented = False
        return fed, change

    def step(self, t_s: float) -> tuple[float | None, Change | None]:
        """The control step at ``t_s``: (gauge pressure setpoint Pa or None, the change)."""
        change = None if self.guard is None else self.guard.update(t_s)
        if self.state is GuardState.VENTED:
            self._vented = True
        if self.state is GuardState.HOLDING:
            p = self.ctrl.p
            if p.stale_action == 'vent' and (self.t_frame is None or t_s - self.t_frame
                                            > p.feedback_timeout_s + p.vent_after_s):
                # no frames at all (the estimator stopped): the stale feedback's vent, as
                # without the guard, not the longer wait of a hold on flagged frames
                return self.ctrl.vent(t_s), change
            return self.ctrl.hold(t_s), change
        if self.state is GuardState.VENTED:
            return self.ctrl.vent(t_s), change
        return self.ctrl.update(t_s), change


class FrameJoin:
    """The position, the quality and the z variance of each image, joined by its stamp (ns).

    The three come on three topics, in no guaranteed order. Positions wait in stamp order;
    quality and variance messages are kept by stamp until their position is taken (those that
    never find one are dropped once older than every position taken).
    """

    def __init__(self, keep: int = 1000) -> None:
        self._frames: deque[tuple[int, float, float]] = deque()   # stamp, z, arrival (s)
        self._quality: dict[int, Quality] = {}
        self._var: dict[int, float] = {}
        self._keep = int(keep)
        #: newest stamp received of each part (-1: none yet)
        self.newest_position = -1
        self.newest_quality = -1
        self.newest_variance = -1

    def add_position(self, stamp_ns: int, z_m: float, arrival_s: float = 0.0) -> None:
        q = self._frames
        if q and q[-1][0] > stamp_ns:      # out of order: to its place
            i = next(k for k, e in enumerate(q) if e[0] > stamp_ns)
            q.insert(i, (stamp_ns, z_m, arrival_s))
        else:
            q.append((stamp_ns, z_m, arrival_s))
        self.newest_position = max(self.newest_position, stamp_ns)

    def add_quality(self, stamp_ns: int, quality: Quality) -> None:
        self._quality[stamp_ns] = quality
        self.newest_quality = max(self.newest_quality, stamp_ns)
        self._bound(self._quality)

    def add_variance(self, stamp_ns: int, z_var_m2: float) -> None:
        self._var[stamp_ns] = z_var_m2
        self.newest_variance = max(self.newest_variance, stamp_ns)
        self._bound(self._var)

    def _bound(self, d: dict[int, object]) -> None:
        while len(d) > self._keep:
            del d[min(d)]

    def complete(self, stamp_ns: int, need_quality: bool, need_variance: bool) -> bool:
        """Whether the parts needed of the image ``stamp_ns`` have come."""
        return ((not need_quality or stamp_ns in self._quality)
                and (not need_variance or stamp_ns in self._var))

    def _pop(self, need_quality: bool, need_variance: bool) -> Frame:
        stamp, z, _ = self._frames.popleft()
        quality, var = self._quality.pop(stamp, None), self._var.pop(stamp, None)
        missing = tuple(name for name, need, got in (('quality', need_quality, quality),
                                                     ('covariance', need_variance, var))
                        if need and got is None)
        frame = Frame(stamp, z, quality, var, missing)
        for d in (self._quality, self._var):
            for old in [s for s in d if s < stamp]:
                del d[old]
        return frame

    def take(self, u_ns: int, need_quality: bool = False, need_variance: bool = False
             ) -> list[Frame]:
        """Sim time: the frames stamped at or before ``u_ns``, oldest first, with what has come
        of their parts (those needed and not come named in ``missing``)."""
        out = []
        while self._frames and self._frames[0][0] <= u_ns:
            out.append(self._pop(need_quality, need_variance))
        return out

    def take_ready(self, now_s: float, wait_s: float, need_quality: bool,
                   need_variance: bool) -> list[Frame]:
        """Wall clock: the oldest frames, in order, while each is complete or has waited
        ``wait_s`` since its position came (then it goes with what it has, the parts needed
        and not come named in ``missing``)."""
        out = []
        while self._frames:
            stamp, _, arrival = self._frames[0]
            if not (self.complete(stamp, need_quality, need_variance)
                    or now_s - arrival >= wait_s):
                break
            out.append(self._pop(need_quality, need_variance))
        return out

    def __len__(self) -> int:
        return len(self._frames)
