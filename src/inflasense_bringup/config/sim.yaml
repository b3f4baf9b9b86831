# Params of launch profile `sim`: the whole closed loop in simulation (`inflasense launch sim`).
# ROS 2 params-file format: one `<node_name>: ros__parameters:` section per node, `/**` for all.
# Each node's engineer keeps its own section; override one value with
# `inflasense launch sim -p NODE.PARAM:=VALUE`.

sim_node:
  ros__parameters:
    scenario: control          # hand disturbance scenario of the closed-loop experiment

camera_node:
  ros__parameters:
    backend: sim               # the simulator's renderer
    framerate: 50.0            # the closed loop ran its camera pipeline at 50 Hz (z only)
    pixel_format: mjpeg        # the stream's JPEG block artefacts, as on the camera
    encoding: mono8
    seed: 0                    # sensor noise seed

features_node:
  ros__parameters: {}

estimator_node:
  ros__parameters:
    # Trained model file (`inflasense train`): the one `scripts/demo` (scripts/reproduce)
    # trains; a relative path is taken from the directory `inflasense launch` runs in (the
    # repository root for scripts/demo). Pass -p estimator_node.model_path:=FILE for another.
    # A missing file stops the launch with one line naming it.
    model_path: bags/reproduce/model.npz
    # The lid's stencil for the lid fit (docs/estimator.md): the lid_pattern.yaml beside a
    # generated bag (scripts/reproduce copies its training run's next to the model, and
    # scripts/demo passes it as -p estimator_node.lid_pattern_file:=FILE). Empty: no fit.
    lid_pattern_file: ''

tof_node:
  ros__parameters:
    backend: sim

mocap_node:
  ros__parameters:
    backend: sim

pressure_node:
  ros__parameters:
    backend: sim
    # tuned on inflasense_sim.plant (control engineer, tests/unit/test_elongation_closed_loop.py)
    kp_duty_per_pa: 0.01
    ki_duty_per_pa_s: 0.2
    i_zone_pa: 5.0
    approach_rate_pa_s: 2.0        # beyond i_zone: integrate only an error that lasted
    stuck_s: 1.0                   # stuck_s without the pressure approaching by itself
    go_time_s: 4.0                 # (approaching: within go_time_s at its present rate)
    # bypass feedforward identified with `inflasense identify feedforward BAG --tol 8`
    # from a recording of this profile on mocap feedback (holds at 164..277 Pa)
    ff_coeffs: [0.0195003, 0.00115532, -1.95288e-06]
    max_pressure_gauge_pa: 400.0   # ~95 mm; the end stop starts near 100 mm (~400 Pa)
    setpoint_margin_pa: 40.0
    trip_margin_pa: 15.0
    hysteresis_pa: 30.0
    setpoint_timeout_s: 0.5
    measurement_timeout_s: 0.25    # 2-core machine under load: a 0.1 s gap happens
    stale_action: vent
    valve_min_duty: 0.1            # MHJ10: ~1 ms opening time of a 10 ms PWM period
    valve_duty_offset: 0.02        # open delay 1.0 ms - close delay 0.8 ms, per 10 ms

elongation_ctrl_node:
  ros__parameters:
    feedback: camera               # camera | mocap | tof (the paper's comparison)
    kp_pa_per_m: 2500.0
    ki_pa_per_m_s: 1500.0
    i_zone_m: 0.0025
    approach_rate_m_s: 0.0005      # beyond the zone: integrate only an error that lasted
    stuck_s: 2.0                   # stuck_s without the elongation approaching by itself
    filter_hz: 0.7
    feedback_timeout_s: 0.25
    stale_action: vent             # stale feedback: open loop on the feedforward, vent
    vent_after_s: 1.0              # if still stale after vent_after_s
    ref_tau_s: 0.5                 # the PI tracks the setpoint through this lag (2-DOF)
    p_max_pa: 350.0
    # camera feedback guard: frames /estimate/quality flags or whose z std (/estimate/pose)
    # exceeds max_z_std_m hold the last trusted pressure, then vent (docs/architecture.md)
    guard: true
    max_z_std_m: 0.003             # above the camera z RMSE, 1.7 / 2.5 mm undisturbed / laterally
                                   # loaded (docs/results.md) [A]
    hold_timeout_s: 2.0            # holding this long on untrusted frames vents
    resume_frames: 5               # trusted frames in a row that end a hold (0.1 s at 50 Hz)
    vent_resume_s: 1.0             # vented: trusted this long before the loop takes over
    # static elongation-pressure curve identified on the plant (open-loop steady states)
    ff_z_m: [0.0126, 0.0158, 0.0194, 0.0261, 0.035, 0.045, 0.0556, 0.0668, 0.0784, 0.0902,
             0.1002]
    ff_p_pa: [64.2, 80.0, 96.0, 121.3, 150.1, 180.0, 211.1, 243.4, 276.7, 314.6, 407.8]

setpoint_sequence:
  ros__parameters:             # the paper's step series (Fig. 7 kind), 7 s a step
    z_m: [0.040, 0.060, 0.050, 0.070, 0.030, 0.080, 0.050]
    hold_s: 7.0                # start-up + 7 x 7 s fit `inflasense launch sim --duration 60`
    wait_for_feedback: camera  # start once the camera pipeline delivers estimates,
    start_delay_s: 1.0         # then 1 s for the loop to take over
    wait_timeout_s: 20.0
    exit_when_done: true       # the setpoint stream ends with the series: the report cuts
                               # the last step there, before the launcher's shutdown
