# Params of launch profile `hardware`: the real rig (`inflasense launch hardware`). Camera ELP
# USBFHD01M-L180 through OpenCV/V4L2, VL6180X ToF and pressure/valves on a LabJack T7 Pro, Vicon.
# ROS 2 params-file format: one `<node_name>: ros__parameters:` section per node, `/**` for all.
# Device addresses differ per rig: override with -p NODE.PARAM:=VALUE or a copy of this file
# given with --config.

camera_node:
  ros__parameters:
    backend: opencv
    # ELP USBFHD01M-L180 on V4L2: MJPG is the format that reaches 640x480 at up to 100 fps
    # (YUYV is USB 2.0-bound to ~30-40 fps). The device's accepted values are in /diagnostics.
    video_device: /dev/video0     # or an index ('0'), a video file, an rtsp:// URL
    pixel_format: mjpeg
    image_width: 640
    image_height: 480
    framerate: 100.0
    encoding: mono8
    # camera_calibration YAML (equidistant model); empty: the nominal ELP calibration
    camera_info_url: ''

features_node:
  ros__parameters:
    # 2: each image's adaptive threshold is split over two threads (the same features in less
    # wall time when a second core is free); 1 on a single-core computer
    threads: 2

estimator_node:
  ros__parameters:
    # Trained model file (`inflasense train`); the launcher refuses to start while it is empty.
    model_path: ''

tof_node:
  ros__parameters:
    backend: labjack              # or i2cdev (a VL6180X on /dev/i2c-N)
    # The T7 (USB: one process at a time; see README "The real rig") and its I2C lines:
    # VL6180X SDA on EIO0 (DIO8), SCL on EIO1 (DIO9); a breakout with its own regulator and
    # pull-ups powered from the T7's VS (5 V) and GND.
    lj_device: ANY                # serial number or IP of the T7
    lj_connection: ANY            # ANY | USB | ETHERNET
    lj_sda_dio: 8
    lj_scl_dio: 9
    # I2C_SPEED_THROTTLE, 0..65535: 65516 ~100 kHz, 1 ~40 Hz, 0 = 65536 ~450 kHz (too fast)
    # [Modbus map, I2C_SPEED_THROTTLE (5102)]
    lj_i2c_throttle: 65516        # ~100 kHz
    i2c_bus: 1                    # i2cdev backend: /dev/i2c-1
    i2c_address: 41               # 0x29
    max_convergence_ms: 49.0      # SYSRANGE__MAX_CONVERGENCE_TIME, 1..63 ms
    io_timeout_s: 0.1
    # part-to-part offset from `inflasense tof calibrate-offset` (target
    # at 50 mm, AN4545); the sensor keeps it only until its next power cycle, so it is
    # written at every connect when enabled
    range_offset_mm: 0
    write_range_offset: false

mocap_node:
  ros__parameters:
    backend: vicon
    vicon_host: localhost:801     # the Vicon Tracker/Nexus PC, host:port
    subject: inflasense           # subject whose origin is the actuator's point of interest
    segment: ''                   # '' = the subject's root segment
    latency_compensation: true
    # Pose of inflasense_base in the Vicon world, written by
    # `inflasense mocap set-origin --collapsed-height-mm H --params FILE`
    base_origin_m: [0.0, 0.0, 0.0]
    base_quat_xyzw: [0.0, 0.0, 0.0, 1.0]

pressure_node:
  ros__parameters:
    backend: labjack
    # Festo MHJ10 valves through their drivers on the T7 lines the backend allows for PWM out
    # (FIO0, FIO2-5; T-Series datasheet 13.2 DIO-EF table, FIO1 not confirmed): inlet on
    # FIO0, outlet (vent) on FIO2; PWM frequency = 80 MHz / divisor / roll = 1 / pwm_period_s
    # (DIO_EF_CLOCK0; 100 Hz = divisor 1, roll 800000).
    lj_device: ANY
    lj_inlet_dio: FIO0
    lj_outlet_dio: FIO2
    pwm_period_s: 0.01
    # Pressure sensor on AIN0 (single-ended), absolute Pa = offset + gain * volts: set both
    # from the sensor's datasheet (here a 0-10 V gauge transmitter of 0-5 kPa on ambient).
    lj_sensor_ain: AIN0
    lj_sensor_offset_pa: 101325.0
    lj_sensor_gain_pa_per_v: 500.0
    lj_sensor_range_v: 10.0
    # Control and safety (control engineer). The gains are the ones tuned on the simulated
    # plant [A]: retune on the rig (start with kp/ki halved), identify the bypass feedforward
    # with `inflasense identify feedforward BAG` from a recording of held pressures.
    kp_duty_per_pa: 0.01
    ki_duty_per_pa_s: 0.2
    i_zone_pa: 5.0
    approach_rate_pa_s: 2.0        # beyond i_zone: integrate only an error that lasted
    stuck_s: 1.0                   # stuck_s without the pressure approaching by itself
    go_time_s: 4.0                 # (approaching: within go_time_s at its present rate)
    ff_coeffs: [0.0165704, 0.00113590, -1.19435e-06]
    max_pressure_gauge_pa: 400.0   # the fabric's limit; never exceeded (setpoints clamped,
    setpoint_margin_pa: 40.0       # over-pressure trip at max - trip_margin: inlet 0, outlet 1)
    trip_margin_pa: 15.0
    hysteresis_pa: 30.0
    setpoint_timeout_s: 0.5
    measurement_timeout_s: 0.1
    stale_action: vent
    valve_min_duty: 0.1            # MHJ10 ~1 ms switching of a 10 ms period [S, weak]
    valve_duty_offset: 0.02

elongation_ctrl_node:
  ros__parameters:
    feedback: camera               # camera | mocap | tof
    kp_pa_per_m: 2500.0            # tuned on the simulated plant [A]: retune on the rig
    ki_pa_per_m_s: 1500.0
    i_zone_m: 0.0025
    approach_rate_m_s: 0.0005      # beyond the zone: integrate only an error that lasted
    stuck_s: 2.0                   # stuck_s without the elongation approaching by itself
    filter_hz: 0.7
    feedback_timeout_s: 0.5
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
    # static elongation-pressure curve: identify on the rig with
    # `inflasense identify static-curve BAG` (holds on mocap feedback)
    ff_z_m: [0.0126, 0.0158, 0.0194, 0.0261, 0.035, 0.045, 0.0556, 0.0668, 0.0784, 0.0902,
             0.1002]
    ff_p_pa: [64.2, 80.0, 96.0, 121.3, 150.1, 180.0, 211.1, 243.4, 276.7, 314.6, 407.8]
    tof_gain: 1.0                  # tof feedback: z = tof_gain * range + tof_offset_m
    tof_offset_m: 0.0              # (from `inflasense tof calibrate`)
