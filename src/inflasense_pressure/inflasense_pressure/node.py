"""pressure_node: the 100 Hz pressure loop between /pressure/setpoint and the two PWM valves.

Subscribes /pressure/setpoint (FluidPressure, absolute Pa); publishes /valves/duty
([inlet, outlet], layout dim "valve"), /pressure/measured (FluidPressure, absolute Pa) and
/diagnostics. Services ``~/emergency_stop`` (vent and latch) and ``~/reset`` (std_srvs/Trigger).
On SIGINT/SIGTERM it calls ``backend.safe_state()`` at once (``on_stop_signal``), then publishes
a final safe duty [0, 1] (acknowledged) before the ROS context goes down.

With ``use_sim_time`` the loop runs on /clock and is a lockstep participant: a setpoint takes
effect at its stamp (the instant elongation_ctrl_node meant it for), not when it arrives; a step
runs once the controller's report says its answer for that instant is out (``LockstepGate``);
and each step reports on /sim/lockstep once its duty is out, so the plant never integrates past
an instant whose duty is undecided.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from rclpy.duration import Duration

from inflasense_common.backend import create_backend
from inflasense_common.contract import P_ATM_PA, qos
from inflasense_common.diagnostics import ERROR, OK, WARN, Diagnostics, RateCounter
from inflasense_common.graph_node import GraphNode
from inflasense_common.lockstep import (
    LockstepGate,
    LockstepReporter,
    PendingSteps,
    StampQueue,
    StepClock,
    on_sim_time,
)
from inflasense_common.node_main import run_node
from inflasense_common.params import check, declare_config
from inflasense_common.stamps import fill_stamp, to_ns

from .backends import BACKENDS
from .controller import SAFE_DUTY, Mode, PressureLoop, PressureLoopParams

#: the command in elongation_ctrl_node's lockstep reports (absolute Pa)
SETPOINT_KEY = 'pressure_setpoint_pa'
SAFE_ACK_TIMEOUT_S = 1.0   # assumed: the launcher's grace before SIGTERM is 5 s


@dataclass(frozen=True)
class PressureConfig:
    """Parameters of pressure_node (pressures gauge Pa unless named otherwise)."""

    backend: str = field(default='sim', metadata={'description': 'sim | labjack'})
    rate_hz: float = field(default=100.0, metadata={'description': 'control rate (Hz)'})
    kp_duty_per_pa: float = field(default=0.01, metadata={
        'description': 'proportional gain (effective opening per Pa)'})
    ki_duty_per_pa_s: float = field(default=0.2, metadata={
        'description': 'integral gain (effective opening per Pa s)'})
    i_zone_pa: float = field(default=5.0, metadata={
        'description': 'errors beyond this (Pa) are integrated only once they lasted stuck_s '
                       'with the pressure not approaching faster than approach_rate_pa_s'})
    approach_rate_pa_s: float = field(default=2.0, metadata={
        'description': 'see i_zone_pa (Pa/s)'})
    stuck_s: float = field(default=1.0, metadata={'description': 'see i_zone_pa (s)'})
    go_time_s: float = field(default=4.0, metadata={
        'description': 'approaching means: fast enough to reach the zone within this (s); a '
                       'slower creep is integrated'})
    ff_coeffs: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata={
        'description': 'bypass feedforward: effective inlet opening = c0 + c1 p + c2 p^2 '
                       '(p gauge Pa); '
                       'identify with: inflasense identify feedforward BAG'})
    max_pressure_gauge_pa: float = field(default=400.0, metadata={
        'description': 'hard pressure limit (gauge Pa), never to be exceeded'})
    setpoint_margin_pa: float = field(default=40.0, metadata={
        'description': 'setpoints are clamped to max_pressure_gauge_pa minus this'})
    trip_margin_pa: float = field(default=15.0, metadata={
        'description': 'over-pressure reaction (inlet 0, outlet 1) from max minus this'})
    hysteresis_pa: float = field(default=30.0, metadata={
        'description': 'the over-pressure reaction ends this far below its trip'})
    setpoint_timeout_s: float = field(default=0.5, metadata={
        'description': 'watchdog: setpoint stream stale after this (s)'})
    measurement_timeout_s: float = field(default=0.1, metadata={
        'description': 'watchdog: pressure measurement stale after this (s)'})
    stale_action: str = field(default='vent', metadata={
        'description': 'vent | hold: on a stale setpoint hold keeps regulating the last one; '
                       'on a stale measurement hold closes both valves'})
    pwm_period_s: float = field(default=0.01, metadata={'description': 'valve PWM period (s)'})
    duty_quantum: float = field(default=0.0, metadata={
        'description': 'duty granularity of the valves (switching time / PWM period); 0: none'})
    sigma_delta: bool = field(default=True, metadata={
        'description': 'dither the duty onto the granularity grid (sigma-delta) instead of '
                       'rounding it'})
    valve_min_duty: float = field(default=0.1, metadata={
        'description': 'shortest pulse (duty) that opens a valve: opening time / PWM period '
                       '[S, weak: MHJ10 ~1 ms of 10 ms]'})
    valve_duty_offset: float = field(default=0.02, metadata={
        'description': 'duty lost per pulse to the switching delays (open minus close delay '
                       'over the period); added to every pulse'})
    lockstep_wait_s: float = field(default=5.0, metadata={
        'description': 'sim time: a step waits this long (s, wall) for the controller\'s answer '
                       'for its instant, then runs without it (counted in /diagnostics)'})
    sensor_noise_pa: float = field(default=1.0, metadata={
        'description': 'sim backend: pressure sensor noise (Pa rms)'})
    sensor_quantum_pa: float = field(default=0.1, metadata={
        'description': 'sim backend: pressure sensor resolution (Pa)'})
    seed: int = field(default=0, metadata={'description': 'sim backend: noise seed'})
    lj_device: str = field(default='ANY', metadata={
        'description': 'labjack: device identifier (serial, IP or ANY)'})
    lj_connection: str = field(default='ANY', metadata={
        'description': 'labjack: connection type ANY | USB | ETHERNET'})
    lj_inlet_dio: str = field(default='FIO0', metadata={
        'description': 'labjack: DIO line of the inlet valve PWM'})
    lj_outlet_dio: str = field(default='FIO2', metadata={
        'description': 'labjack: DIO line of the outlet valve PWM'})
    lj_sensor_ain: str = field(default='AIN0', metadata={
        'description': 'labjack: analog input of the pressure sensor'})
    lj_sensor_offset_pa: float = field(default=P_ATM_PA, metadata={
        'description': 'labjack: absolute pressure (Pa) at 0 V sensor output'})
    lj_sensor_gain_pa_per_v: float = field(default=500.0, metadata={
        'description': 'labjack: sensor gain (Pa per V)'})
    lj_sensor_range_v: float = field(default=10.0, metadata={
        'description': 'labjack: AIN range (V)'})

    def validate(self) -> None:
        BACKENDS.check(self.backend)
        check(0 < self.rate_hz <= 1000, 'rate_hz', 'in (0, 1000]', self.rate_hz)
        check(self.kp_duty_per_pa >= 0, 'kp_duty_per_pa', '>= 0', self.kp_duty_per_pa)
        check(self.ki_duty_per_pa_s >= 0, 'ki_duty_per_pa_s', '>= 0', self.ki_duty_per_pa_s)
        check(self.i_zone_pa > 0, 'i_zone_pa', '> 0', self.i_zone_pa)
        check(self.go_time_s > 0, 'go_time_s', '> 0', self.go_time_s)
        check(1 <= len(self.ff_coeffs) <= 4, 'ff_coeffs', '1 to 4 coefficients', self.ff_coeffs)
        check(self.max_pressure_gauge_pa > 0, 'max_pressure_gauge_pa', '> 0',
              self.max_pressure_gauge_pa)
        check(0 <= self.trip_margin_pa < self.setpoint_margin_pa < self.max_pressure_gauge_pa,
              'setpoint_margin_pa', 'greater than trip_margin_pa and below the max',
              self.setpoint_margin_pa)
        check(self.hysteresis_pa >= 0, 'hysteresis_pa', '>= 0', self.hysteresis_pa)
        check(self.setpoint_timeout_s > 0, 'setpoint_timeout_s', '> 0', self.setpoint_timeout_s)
        check(self.measurement_timeout_s > 0, 'measurement_timeout_s', '> 0',
              self.measurement_timeout_s)
        check(self.stale_action in ('vent', 'hold'), 'stale_action', 'vent or hold',
              self.stale_action)
        check(self.pwm_period_s > 0, 'pwm_period_s', '> 0', self.pwm_period_s)
        check(self.lockstep_wait_s > 0, 'lockstep_wait_s', '> 0', self.lockstep_wait_s)
        check(0 <= self.duty_quantum < 1, 'duty_quantum', 'in [0, 1)', self.duty_quantum)
        check(0 <= self.valve_duty_offset <= self.valve_min_duty < 1, 'valve_min_duty',
              'in [valve_duty_offset, 1)', self.valve_min_duty)

    def loop_params(self) -> PressureLoopParams:
        return PressureLoopParams(
            kp_duty_per_pa=self.kp_duty_per_pa, ki_duty_per_pa_s=self.ki_duty_per_pa_s,
            i_zone_pa=self.i_zone_pa, approach_rate_pa_s=self.approach_rate_pa_s,
            stuck_s=self.stuck_s, go_time_s=self.go_time_s,
            ff_coeffs=tuple(self.ff_coeffs), max_pressure_gauge_pa=self.max_pressure_gauge_pa,
            setpoint_margin_pa=self.setpoint_margin_pa, trip_margin_pa=self.trip_margin_pa,
            hysteresis_pa=self.hysteresis_pa, setpoint_timeout_s=self.setpoint_timeout_s,
            measurement_timeout_s=self.measurement_timeout_s, stale_action=self.stale_action,
            duty_quantum=self.duty_quantum, sigma_delta=self.sigma_delta,
            valve_min_duty=self.valve_min_duty, valve_duty_offset=self.valve_duty_offset)


class PressureNode(GraphNode):
    """The pressure loop as a node (a thin shell over :class:`PressureLoop`)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('pressure_node', **kwargs)
        from sensor_msgs.msg import FluidPressure
        from std_msgs.msg import Float32MultiArray, MultiArrayDimension
        from std_srvs.srv import Trigger
        self.cfg = declare_config(self, PressureConfig)
        self.loop = PressureLoop(self.cfg.loop_params())
        self.clock = StepClock(self)
        self._period_ns = int(round(1e9 / self.cfg.rate_hz))
        self._setpoints = StampQueue()        # sim time: setpoints (gauge Pa) by stamp
        self._pending = PendingSteps(self._period_ns, self.cfg.lockstep_wait_s)
        self.lockstep_timeouts = 0
        self.backend = create_backend(
            self, BACKENDS, self.cfg,
            on_bad_state=lambda r: self.get_logger().error(r, throttle_duration_sec=2.0))
        self.backend.open()
        self._FluidPressure = FluidPressure
        self._duty_msg = Float32MultiArray()
        self._duty_msg.layout.dim = [MultiArrayDimension(label='valve', size=2, stride=2)]
        self._pub_duty = self.create_publisher(Float32MultiArray, '/valves/duty',
                                               qos('/valves/duty'))
        self._pub_meas = self.create_publisher(FluidPressure, '/pressure/measured',
                                               qos('/pressure/measured'))
        self.create_subscription(FluidPressure, '/pressure/setpoint', self._on_setpoint,
                                 qos('/pressure/setpoint'))
        self.create_service(Trigger, '~/emergency_stop', self._on_estop)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._rate = RateCounter()
        self._refused = 0
        self._last_mode = Mode.IDLE
        self._closed = False
        self._safe_published = False
        self._diag = Diagnostics(self, self._status, hardware_id=self.cfg.backend)
        self._stopping = False
        self._valve_lock = threading.Lock()   # a stop signal's safe state vs a running tick
        self._timer = self.create_timer(1.0 / self.cfg.rate_hz, self._tick)
        self.lockstep = LockstepReporter(self, state_lead_s=0.0,
                                         sim_state=self.cfg.backend == 'sim')
        if self.lockstep.active:
            from rclpy.clock import Clock, ClockType
            self._gate = LockstepGate(self, on_change=self._run_ready)
            # a simulated sensor reads the plant's state of the step's instant: the step waits
            # for it (a real one reads now, and has no such method)
            self._has_state = getattr(self.backend, 'ready', lambda at_ns: True)
            if hasattr(self.backend, 'on_state'):
                self.backend.on_state(self._run_ready)
            self.create_timer(0.1, self._check_wait, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.lockstep.join()
        self.get_logger().info(
            f'pressure loop at {self.cfg.rate_hz:g} Hz, backend {self.cfg.backend}, '
            f'limit {self.cfg.max_pressure_gauge_pa:g} Pa gauge')

    # --- callbacks: message -> plain values -> library -> message -------------------------
    def _on_setpoint(self, msg: Any) -> None:
        if self.clock.sim:
            stamp = to_ns(msg.header.stamp)
            if on_sim_time(stamp) and self._gate.supplies(SETPOINT_KEY):
                return       # a participant's: its reports carry it (see _run_ready)
            if not on_sim_time(stamp):
                stamp = self.clock.now_ns()    # a user's, on the wall clock: at the next step
            self._setpoints.push(stamp, msg.fluid_pressure - P_ATM_PA)
            return
        self._take_setpoint(self.clock.now_s(), msg.fluid_pressure - P_ATM_PA)

    def _take_setpoint(self, t: float, p_gauge_pa: float) -> None:
        ok, reason = self.loop.set_setpoint(t, p_gauge_pa)
        if not ok:
            self._refused += 1
            self.get_logger().warning(f'/pressure/setpoint refused: {reason}',
                                      throttle_duration_sec=1.0)
        elif reason:
            self.get_logger().warning(reason, throttle_duration_sec=1.0)

    def _tick(self) -> None:
        if not self.clock.sim:
            self._step(self.clock.now_s(), None)
            return
        self._pending.add_due(self.clock.now_ns())
        self._run_ready()

    def _run_ready(self, force: bool = False) -> None:
        """Sim time: the pending steps whose setpoints have come (the gate), in order."""
        while self._pending and (force or (self._gate.allows(self._pending.head_ns)
                                           and self._has_state(self._pending.head_ns))):
            t_ns = self._pending.pop()
            force = False
            for stamp, value in self._gate.take(SETPOINT_KEY, t_ns):
                if value:
                    self._setpoints.push(stamp, float(value) - P_ATM_PA)
            for stamp, p in self._setpoints.take(t_ns):
                self._take_setpoint(self.clock.stamp_s(stamp), p)
            inlet, outlet = self._step(self.clock.stamp_s(t_ns), t_ns)
            self.lockstep.report(t_ns + self._period_ns, valve_duty=f'{inlet!r},{outlet!r}')

    def _check_wait(self) -> None:
        if self._pending.overdue():
            self.lockstep_timeouts += 1
            self.get_logger().warning(
                f'no answer of the controller for sim time '
                f'{self.clock.stamp_s(self._pending.head_ns):.3f} s after '
                f'{self.cfg.lockstep_wait_s:g} s: stepping without it', throttle_duration_sec=5.0)
            self._run_ready(force=True)

    def _step(self, t: float, t_ns: int | None) -> tuple[float, float]:
        """One step of the loop at ``t`` (sim time: at the instant ``t_ns``): the duty."""
        p_abs = (self.backend.read_pressure_pa() if t_ns is None
                 else self.backend.read_pressure_pa(at_ns=t_ns))
        self.loop.measure(t, None if p_abs is None else p_abs - P_ATM_PA)
        out = self.loop.update(t)
        with self._valve_lock:
            if self._stopping:   # a stop signal made the valves safe: they stay so
                return SAFE_DUTY
            if out.mode != Mode.RUN and (out.inlet, out.outlet) == SAFE_DUTY:
                self.backend.safe_state()
            else:
                self.backend.write_duty(out.inlet, out.outlet)
            self._publish_duty(out.inlet, out.outlet)
        if p_abs is not None:
            m = self._FluidPressure(fluid_pressure=float(p_abs), variance=0.0)
            if t_ns is None:
                m.header.stamp = self.get_clock().now().to_msg()
            else:
                fill_stamp(m.header.stamp, t_ns)
            m.header.frame_id = 'inflasense_base'
            self._pub_meas.publish(m)
        if out.mode != self._last_mode:
            # one call site per severity: rclpy refuses to change a call site's severity
            text = f'mode {self._last_mode.value} -> {out.mode.value}'
            if out.mode in (Mode.RUN, Mode.IDLE):
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)
            self._last_mode = out.mode
        self._rate.tick()
        return float(out.inlet), float(out.outlet)

    def _publish_duty(self, inlet: float, outlet: float) -> None:
        self._duty_msg.data = [float(inlet), float(outlet)]
        self._pub_duty.publish(self._duty_msg)

    def _on_estop(self, request: Any, response: Any) -> Any:
        self.loop.estop()
        self.backend.safe_state()
        self._publish_duty(*SAFE_DUTY)
        self.get_logger().warning('emergency stop: vented and latched until ~/reset')
        response.success, response.message = True, 'vented and latched'
        return response

    def _on_reset(self, request: Any, response: Any) -> Any:
        was = self.loop.estopped
        self.loop.reset()
        self.get_logger().info('reset: waiting for a fresh setpoint')
        response.success = True
        response.message = 'e-stop cleared' if was else 'was not latched'
        return response

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        mode = self.loop.mode
        level = OK if mode in (Mode.RUN, Mode.IDLE) else (
            ERROR if mode in (Mode.ESTOP, Mode.OVERPRESSURE) else WARN)
        vals: dict[str, Any] = {
            'rate_hz': f'{self._rate.rate_hz():.1f}', 'mode': mode.value,
            'setpoint_gauge_pa': self.loop.setpoint_pa, 'measured_gauge_pa': self.loop.measured_pa,
            'max_measured_gauge_pa': self.loop.max_measured_pa, 'refused': self._refused}
        if self.lockstep.active:
            vals['lockstep_timeouts'] = self.lockstep_timeouts
        vals.update(self.backend.status())
        return level, mode.value, vals

    # --- shutdown --------------------------------------------------------------------------
    def on_stop_signal(self) -> None:
        """SIGINT/SIGTERM (run_node calls it from its signal thread, the spin still running):
        the valves safe at once, and no tick writes them again; the safe duty is published by
        :meth:`close`, which run_node calls next, while the context is still up."""
        with self._valve_lock:
            self._stopping = True
            self.backend.safe_state()

    def _go_safe(self) -> None:
        """Valves safe, then the safe duty published and acknowledged by its readers.

        The wait matters: a reliable sample still unacknowledged when the writer is destroyed a
        moment later is dropped, and the last duty a recorder or the plant saw would be a
        running one. It is bounded, because a reader that died with the graph never acks.
        """
        self._timer.cancel()
        with self._valve_lock:
            self._stopping = True
        try:
            self.backend.safe_state()
        finally:
            if not self._safe_published:
                try:
                    self._publish_duty(*SAFE_DUTY)
                    self._pub_duty.wait_for_all_acked(Duration(seconds=SAFE_ACK_TIMEOUT_S))
                    self._safe_published = True
                except Exception:  # the context may be gone already; the backend is what counts
                    pass

    def close(self) -> None:
        """Valves to the safe state, final safe duty published, backend released."""
        if self._closed:
            return
        self._closed = True
        self._go_safe()
        self.backend.close()


def main(args: list[str] | None = None) -> int:
    return run_node(PressureNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
