# ros__parameters of the spine graph (README, 'The node graph'), passed with --params-file.
# Node keys are written `/**/<node>` so they match the nodes in any namespace (/spine by
# default): a bare `<node>:` key only matches a node in the root namespace.
/**/current_allocator:  # any namespace (nodes run under /spine); a bare 'current_allocator:' key would not match /spine/current_allocator
  ros__parameters:
    current_limit_a: 3.0      # A, [0.01, 3]
    torque_limit_nm: 1.5      # N·m, [0.001, 1.5]
    input_timeout_s: 0.05     # s, [0.001, 1]; stale torque command or joint_states → zeros
    torque_map_file: ''       # '' = shipped config/torque_map_coil1.csv (coil 2 mirrored)
    torque_map_coil2_file: '' # coil-2 map, signed torque ('' = mirror of coil 1): the plant's coil-2 map, if it has one
/**/joint_controller:  # any namespace (nodes run under /spine); a bare 'joint_controller:' key would not match /spine/joint_controller
  ros__parameters:
    # Eq. 7 PD gains of joints 1..5; run-time changeable (ros2 param set).
    # Shipped for the simulated graph: low PD gains + the inertial feed-forward on the exact
    # model (with the top I-core). The feed-forward is NOT in the paper. Measured in the
    # lockstep graph (spine_demo, 3 deg / 1 Hz): RMS error 0.6-1.4 % (swing) and 0.6-1.3 %
    # (pi/3) of the amplitude. The paper's law alone (dynamics_model: paper,
    # inertial_feedforward: false, core DEFAULT_GAINS kp [5.0, 3.7, 2.4, 1.25, 0.4],
    # kd [0.03, 0.022, 0.014, 0.0075, 0.0024]) gives 30-47 % and 56-107 %: this plant's
    # current loop (buck converters cannot reverse voltage) and coupled chain do not allow
    # PD gains high enough for 5 % (README, "Closed-loop tracking").
    kp: [7.0, 5.7, 4.4, 3.25, 2.4]                # N·m/rad, each in [0, 200]
    kd: [0.0175, 0.01425, 0.011, 0.008125, 0.006]  # N·m·s/rad, each in [0, 10]
    gravity_compensation: true    # add g(θ) at the measured θ (Eq. 5, or exact with 'exact')
    spring_compensation: true     # add K·θ (Table I springs) at the measured θ
    inertial_feedforward: true    # add M·θ̈_ref (+ c(θ, θ̇) with 'exact'); not in the paper
    dynamics_model: exact         # 'paper' (Eq. 3/5, the paper's) | 'exact' (with the top I-core)
    swing_damping_ratio: 0.5      # modal damping of the slowest (swing) mode, [0, 2]; not in the paper
    torque_limit_nm: 1.5          # N·m, [0.001, 1.5]
    input_timeout_s: 0.05         # s, [0.001, 1]; stale joint_states → zero torque (steady clock)
    model_file: ''                # '' = shipped config/spine_model.yaml; read at start
    wait_for_reference: false     # hold a state until its reference arrives (<= input_timeout_s / 2); lockstep sets it (read only)
    # Delay compensation (not in the paper; docs/control.md): control the state predicted
    # for when the command acts (model-based observer + exact-model prediction over the
    # loop latency) and send the predicted angle for the coil look-up. Without it the loop
    # holds only ~3 ms of latency; with it, 10 ms +- 1 ms (latency study, README).
    delay_compensation: true      # read only
    latency_s: -1.0               # s; -1 = as measured by the plant (loop_latency topic)
    observer_position_gain: 0.5   # share of the position innovation per ms (scaled to the period), (0, 1], read only
    observer_velocity_gain: 0.03  # velocity correction x innovation / period, [0, 1], read only
    torque_map_file: ''           # the allocator's coil-1 map ('' = shipped), for the prediction; read only
    torque_map_coil2_file: ''     # the allocator's coil-2 map ('' = mirror), for the prediction; read only
/**/trajectory_generator:  # any namespace (nodes run under /spine); a bare 'trajectory_generator:' key would not match /spine/trajectory_generator
  ros__parameters:
    publish_rate_hz: 500.0            # Hz, [10, 2000], read only (restart to change)
    joint_range_deg: 4.5              # ±deg accepted, [0.1, 4.5], read only
    max_frequency_hz: 2.0             # Hz, highest accepted motion frequency, [0.01, 5]
    ramp_cycles: 1.0                  # wave envelope ramp, in periods of the wave, [0.1, 10]
    setpoint_max_velocity_rad_s: 0.2  # rad/s, peak speed of a setpoint move, [0.001, 2]
    stop_deceleration_rad_s2: 2.0     # rad/s², peak deceleration of a stop, [0.01, 100]
    # [] = none, or [amplitude_rad, frequency_hz, phase_shift_rad, cycles] started with the
    # first joint_states, e.g. [0.05236, 1.0, 0.0, 0.0] (3 deg, 1 Hz swing until stopped)
    start_motion: []
/**/sim_plant:
  ros__parameters:
    mode: paced                  # 'paced' | 'lockstep' (spine_bringup --mode sets it)
    rate_hz: 1000                # Hz, step rate (integer, 100..5000)

/**/hw_bridge:
  ros__parameters:
    # Serial link (read at configure; change + cleanup/configure to apply)
    port: /dev/ttyACM0          # device path, pty path or pyserial URL (socket://host:port, loop://)
    baud_rate: 921600           # UART rate, baud (8N1)
    read_timeout_s: 0.01        # reader-thread blocking read, s
    write_timeout_s: 0.01       # blocking write limit, s
    link_timeout_s: 0.05        # no valid STATE for this long = link down, s (>= 2/state_rate_hz)
    connect_timeout_s: 0.5      # after an open, wait this long for the first STATE before backing off, s
    reconnect_min_s: 0.05       # first reopen delay after a loss, s (doubles per failed attempt)
    reconnect_max_s: 2.0        # longest reopen delay, s
    heartbeat_rate_hz: 10.0     # HEARTBEAT rate for the round-trip latency, Hz (0 = off)
    # MCU CONFIG (sent on activate and on every reopen while active; run-time changes re-send it)
    current_limit_a: 3.0        # set-point clamp and MCU limit, A (<= 3)
    watchdog_s: 0.05            # MCU set-point watchdog, s
    pi_kp_v_per_a: 45.0         # current-loop Kp, V/A
    pi_ki_v_per_a_s: 6000.0     # current-loop Ki, V/(A*s)
    state_rate_hz: 1000         # MCU STATE rate, Hz
    # Encoder calibration, joints 1..5: counts = offset + amplitude*sin(gain*theta). Floats!
    encoder_offset: [2048.0, 2048.0, 2048.0, 2048.0, 2048.0]
    encoder_amplitude: [1800.0, 1800.0, 1800.0, 1800.0, 1800.0]
    encoder_gain: [10.0, 10.0, 10.0, 10.0, 10.0]
    velocity_cutoff_hz: 100.0   # low-pass of the finite-difference velocity, Hz
    publish_effort: true        # effort = net coil torque from measured currents via the torque map
    command_playout: false      # true: stamped commands as SETPOINT_AT, acting at their state's MCU time + p90 arrival age
                                # (MCU jitter buffer; for links with >= 10 ms of latency, docs/control.md)
    torque_map_file: ''         # coil-1 torque map CSV ('' = shipped)
    torque_map_coil2_file: ''   # coil-2 torque map CSV ('' = mirror of coil 1)
    autostart: true             # configure + activate at start (retries a failed configure)
    clock_source: host          # joint_states stamps: host = ROS time at read; mcu = MCU time, also on /clock (read only)
