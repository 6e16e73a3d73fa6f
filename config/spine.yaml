# ros__parameters of the spine graph (DESIGN.md section 3), passed with --params-file.
# Node keys are written `/**/<node>` so they match the nodes in any namespace (/spine by
# default): a bare `<node>:` key only matches a node in the root namespace.
/**/current_allocator:  # any namespace (nodes run under /spine); a bare 'current_allocator:' key would not match /spine/current_allocator
  ros__parameters:
    current_limit_a: 3.0      # A, [0.01, 3]
    torque_limit_nm: 1.5      # N·m, [0.001, 1.5]
    input_timeout_s: 0.05     # s, [0.001, 1]; stale torque command or joint_states → zeros
    torque_map_file: ''       # '' = shipped config/torque_map_coil1.csv (coil 2 mirrored)
/**/joint_controller:  # any namespace (nodes run under /spine); a bare 'joint_controller:' key would not match /spine/joint_controller
  ros__parameters:
    # Eq. 7 PD gains of joints 1..5 (defaults = core DEFAULT_GAINS); run-time changeable.
    # Candidate for the simulated graph (offline: 1.4-1.5 % RMS, stable with one extra sample
    # of delay and ±10 % inertia; NOT yet stable in the ROS lockstep graph, see issue 3):
    #   kp [7.0, 5.7, 4.4, 3.25, 2.4], kd [0.0175, 0.01425, 0.011, 0.008125, 0.006],
    #   inertial_feedforward: true, dynamics_model: exact  (feed-forward is NOT in the paper)
    kp: [5.0, 3.7, 2.4, 1.25, 0.4]          # N·m/rad, each in [0, 200]
    kd: [0.03, 0.022, 0.014, 0.0075, 0.0024]  # N·m·s/rad, each in [0, 10]
    gravity_compensation: true    # add g(θ) at the measured θ (Eq. 5, or exact with 'exact')
    spring_compensation: true     # add K·θ (Table I springs) at the measured θ
    inertial_feedforward: false   # add M·θ̈_ref (+ c(θ, θ̇) with 'exact'); not in the paper
    dynamics_model: paper         # 'paper' (Eq. 3/5, the paper's) | 'exact' (with the top I-core)
    torque_limit_nm: 1.5          # N·m, [0.001, 1.5]
    input_timeout_s: 0.05         # s, [0.001, 1]; stale joint_states → zero torque (steady clock)
    model_file: ''                # '' = shipped config/spine_model.yaml; read at start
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
