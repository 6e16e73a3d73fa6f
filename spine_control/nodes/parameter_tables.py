"""The ROS parameters of the spine_control nodes, one table per node (ROS-free).

Each table is a tuple of :class:`~spine_control.core.parameter_spec.ParameterSpec`; its node
declares it with :func:`spine_control.nodes.parameters.declare_table` and prints it in
``--help`` with :func:`spine_control.core.parameter_spec.render_help`; the test of
config/spine.yaml checks the shipped values against it. Importing this module does not
import rclpy (a launcher or a test can read the tables without starting ROS).
"""

from __future__ import annotations

from spine_control.core.control import DEFAULT_GAINS, DEFAULT_TORQUE_LIMIT_NM, MAX_HORIZON_S
from spine_control.core.parameter_spec import ParameterSpec
from spine_control.core.params import N_JOINTS
from spine_control.viewer.payloads import DEFAULT_RATE_HZ, MAX_RATE_HZ, MIN_RATE_HZ

P = ParameterSpec

DEFAULT_HOST = '127.0.0.1'
"""spine_viewer: the address its WebSocket server binds by default (this machine only)."""
DEFAULT_PORT = 8765
"""spine_viewer: the TCP port of its WebSocket server by default (Foxglove's)."""

KP_RANGE = (0.0, 200.0)
KD_RANGE = (0.0, 10.0)

JOINT_CONTROLLER: tuple[ParameterSpec, ...] = (
    P('kp', [float(value) for value in DEFAULT_GAINS.kp],
      'Proportional gains of joints 1..5, N·m/rad', value_range=KP_RANGE, length=N_JOINTS),
    P('kd', [float(value) for value in DEFAULT_GAINS.kd],
      'Derivative gains of joints 1..5, N·m·s/rad', value_range=KD_RANGE, length=N_JOINTS),
    P('gravity_compensation', True, 'Add g(θ) (Eq. 5) at the measured θ'),
    P('spring_compensation', True, 'Add K·θ (Table I springs) at the measured θ'),
    P('inertial_feedforward', False, 'Add M·θ̈_ref (Eq. 3; not in the paper, off by default)'),
    P('dynamics_model', 'paper',
      "Controller model: 'paper' (Eq. 5 gravity, constant Eq. 3 M, the paper's) or "
      "'exact' (exact chain with the top I-core: exact g(θ), feed-forward "
      'M(θ)·θ̈_ref + c(θ, θ̇))'),
    P('swing_damping_ratio', 0.0,
      'Damping ratio added to the slowest closed-loop mode (the in-phase swing) by '
      'modal damping; 0 = none (the paper). The PD gains leave it almost undamped',
      value_range=(0.0, 2.0)),
    P('torque_limit_nm', DEFAULT_TORQUE_LIMIT_NM,
      'Symmetric torque limit, N·m (never above 1.5)', value_range=(0.001, 1.5)),
    P('input_timeout_s', 0.05, 'joint_states older than this (steady clock) → zero torque, s',
      value_range=(0.001, 1.0)),
    P('wait_for_reference', False,
      "Hold each joint_states until the generator's reference for its stamp "
      'arrives (at most half of input_timeout_s of steady time, then extrapolate): '
      'for a lockstep simulation, where the plant waits for this node and a '
      'generator slowed by a busy machine would otherwise leave it extrapolating '
      'stale references (read only; spine_bringup --mode lockstep sets it)',
      read_only=True),
    P('model_file', '',
      "Spine model YAML ('' = shipped config/spine_model.yaml), read at start", read_only=True),
    P('delay_compensation', False,
      'Control the state predicted for when the command acts (model-based observer '
      'and prediction over the loop latency, docs/control.md) and send the predicted '
      'angle for the coil look-up; false = the law on the measured state (the paper)',
      read_only=True),
    P('latency_s', -1.0,
      'State → application latency to compensate, s; -1 = as measured by the plant '
      '(loop_latency topic), 0 until the first measurement',
      value_range=(-1.0, MAX_HORIZON_S)),
    P('observer_position_gain', 0.5,
      'Delay compensation observer: share of the position innovation per millisecond '
      '(per sample of period T: 1 - (1 - gain)^(T / 1 ms))',
      value_range=(0.01, 1.0), read_only=True),
    P('observer_velocity_gain', 0.03,
      'Delay compensation observer: velocity correction per sample, '
      '× innovation / period', value_range=(0.0, 1.0), read_only=True),
    P('torque_map_file', '',
      "Coil-1 torque map CSV of the allocator ('' = shipped), for the prediction; "
      'read at start', read_only=True),
    P('torque_map_coil2_file', '',
      "Coil-2 torque map CSV of the allocator ('' = mirror of coil 1), for the "
      'prediction; read at start', read_only=True),
)
"""joint_controller (``config/spine.yaml`` sets the shipped law)."""

TRAJECTORY_GENERATOR: tuple[ParameterSpec, ...] = (
    P('publish_rate_hz', 500.0, 'Rate of joint_reference, Hz (restart to change)',
      value_range=(10.0, 2000.0), read_only=True),
    P('follow_joint_states', False,
      'Publish joint_reference at the stamps of joint_states (every 1/publish_rate_hz '
      'of their time) instead of on a timer: exact and deterministic in a lockstep '
      'simulation, whose /clock a timer can only sample irregularly (read only)',
      read_only=True),
    P('joint_range_deg', 4.5, 'Accepted joint range ±deg (mechanical ±4.5 deg)',
      value_range=(0.1, 4.5), read_only=True),
    P('max_frequency_hz', 2.0, 'Highest accepted motion frequency, Hz',
      value_range=(0.01, 5.0)),
    P('ramp_cycles', 1.0, 'Envelope ramp-up/-down of a wave, in periods of the wave',
      value_range=(0.1, 10.0)),
    P('setpoint_max_velocity_rad_s', 0.2, 'Peak joint speed of a setpoint move, rad/s',
      value_range=(0.001, 2.0)),
    P('stop_deceleration_rad_s2', 2.0, 'Peak deceleration of a stop, rad/s²',
      value_range=(0.01, 100.0)),
    P('start_motion', None,
      '[] or [amplitude_rad, frequency_hz, phase_shift_rad, cycles]: a '
      'motion_command started once the first joint_states arrives',
      kind='double_array', constraints='empty or 4 values, validated like motion_command'),
)
"""trajectory_generator."""

MAX_CURRENT_A = 3.0
"""current_allocator: highest coil current limit, A."""
MAX_TORQUE_NM = 1.5
"""current_allocator: highest actuator torque limit, N·m."""

CURRENT_ALLOCATOR: tuple[ParameterSpec, ...] = (
    P('current_limit_a', MAX_CURRENT_A, 'Coil current limit, A (never above 3)',
      value_range=(0.01, MAX_CURRENT_A)),
    P('torque_limit_nm', MAX_TORQUE_NM, 'Actuator torque limit, N·m (never above 1.5)',
      value_range=(0.001, MAX_TORQUE_NM)),
    P('input_timeout_s', 0.05,
      'Torque command or joint_states older than this (steady clock) → zero current, s',
      value_range=(0.001, 1.0)),
    P('torque_map_file', '',
      "Coil-1 torque map CSV ('' = shipped config/torque_map_coil1.csv), read at start",
      read_only=True),
    P('torque_map_coil2_file', '',
      "Coil-2 torque map CSV, signed torque ('' = mirror of coil 1), read at start",
      read_only=True),
)
"""current_allocator."""

BAG_RECORDER: tuple[ParameterSpec, ...] = (
    P('output', '', "Bag directory to create ('' = rosbag2_<date>-<time>)", read_only=True),
    # Typed but without a default (an empty list literal would be a byte array).
    P('topics', None, 'Topics to record (unset = /spine/* and /diagnostics)',
      read_only=True, kind='string_array'),
    P('all_topics', False, 'Record every (non-hidden) topic', read_only=True),
    P('max_bag_duration_s', 0.0, 'Split: start a new file after this many seconds (0 = never)',
      value_range=(0.0, 1e7), read_only=True),
    P('max_bag_size', 0, 'Split: start a new file at this many bytes (0 = never)',
      value_range=(0, 2**62), read_only=True),
    P('compression_mode', 'none', "rosbag2 compression mode: 'none', 'file' or 'message'",
      read_only=True),
    P('compression_format', 'zstd', "Compression format: 'zstd'", read_only=True),
    P('storage_preset_profile', 'none',
      "MCAP preset: 'none', 'fastwrite', 'zstd_fast' or 'zstd_small' (the zstd "
      'ones compress the MCAP chunks)', read_only=True),
    P('queue_depth', 10000, 'Subscription queue depth (keep-last)',
      value_range=(1, 1_000_000), read_only=True),
    P('discovery_period_s', 1.0, 'Period of the topic discovery poll, s',
      value_range=(0.01, 60.0), read_only=True),
    P('chunk_interval_s', 1.0,
      'Write and flush the pending MCAP chunk at least this often, s (what a crash '
      'can lose)', value_range=(0.01, 3600.0), read_only=True),
    P('gap_threshold_s', 0.5,
      'A streaming topic silent for longer than this has a gap (steady clock), s',
      value_range=(0.001, 3600.0), read_only=True),
)
"""bag_recorder (all read at start; the command-line options set some of them)."""

ROBOT_DESCRIPTION: tuple[ParameterSpec, ...] = (
    P('model_file', '', "spine model YAML ('' = shipped config/spine_model.yaml; read at start)",
      read_only=True),
)
"""robot_description."""

SPINE_VIEWER: tuple[ParameterSpec, ...] = (
    P('rate_hz', DEFAULT_RATE_HZ, 'Rate of everything sent to Foxglove clients, Hz '
      '(newest sample per topic; read at start)', value_range=(MIN_RATE_HZ, MAX_RATE_HZ),
      read_only=True),
    P('host', DEFAULT_HOST, 'Address the WebSocket server binds '
      '(127.0.0.1: this machine only; 0.0.0.0: every interface)', read_only=True),
    P('port', DEFAULT_PORT, 'TCP port of the WebSocket server (0 = any free port, logged)',
      value_range=(0, 65535), read_only=True),
    P('model_file', '', "spine model YAML of the link frames ('' = shipped "
      'config/spine_model.yaml; read at start)', read_only=True),
    P('wait_notice_s', 5.0, 'Period of the "waiting for the graph" message, s',
      value_range=(0.5, 60.0), read_only=True),
    P('urdf_period_s', 1.0, 'Period at which the URDF is re-sent (for clients '
      'that subscribe later), s', value_range=(0.1, 60.0), read_only=True),
)
"""spine_viewer (all read at start)."""

TABLES: dict[str, tuple[ParameterSpec, ...]] = {
    'joint_controller': JOINT_CONTROLLER,
    'trajectory_generator': TRAJECTORY_GENERATOR,
    'current_allocator': CURRENT_ALLOCATOR,
    'bag_recorder': BAG_RECORDER,
    'robot_description': ROBOT_DESCRIPTION,
    'spine_viewer': SPINE_VIEWER,
}
"""Every table, by node name."""
