"""``sim_plant``'s parameters, written once (ROS-free): the node's own, then the plant's
options (:data:`~spine_sim.plant_config.PLANT_CONFIG_FIELDS`, read only) under their dotted
names, then the start angles. The node declares the table and prints it in ``--help``."""

from __future__ import annotations

from spine_control.core.parameter_spec import ParameterSpec
from spine_control.core.params import N_JOINTS
from spine_sim.plant_config import PLANT_CONFIG_FIELDS

MODES = ('paced', 'lockstep')
"""Values of ``mode``."""
INITIAL_POSITIONS = 'initial_positions_deg'

PLANT_FIELDS = tuple(item for item in PLANT_CONFIG_FIELDS if item.name != 'initial_positions_rad')
"""Plant options declared as parameters under their dotted names (``current_loop.kp_v_per_a``,
nested YAML ``current_loop: {kp_v_per_a: …}``); start positions are ``initial_positions_deg``."""

P = ParameterSpec

SIM_PLANT: tuple[ParameterSpec, ...] = (
    P('mode', 'paced', "'paced' (wall-time timer) or 'lockstep' (one step "
      'per received coil_current_command)', read_only=True),
    P('rate_hz', 1000, 'step rate, Hz: each step advances 1/rate_hz of sim '
      'time and publishes the state; a whole multiple of physics_timestep_s',
      value_range=(100, 5000), read_only=True),
    P('real_time_factor', 1.0, 'paced mode: sim seconds per wall second '
      '(1.0 = wall time)', value_range=(0.01, 100.0)),
    P('input_timeout_s', 0.05, 'paced mode: a command older than this '
      '(steady clock) is replaced by zero current, s', value_range=(0.001, 10.0)),
    P('lockstep_idle_s', 0.1, 'lockstep mode: after this long without a '
      'step (steady clock) the plant idles, see lockstep_advance_when_idle, s',
      value_range=(0.005, 10.0)),
    P('lockstep_stall_tolerance_s', 1.0, 'lockstep mode: once a controller '
      'has answered, wait at least this long (steady clock) after its last answer '
      'before idling, so a controller stalled by a busy machine finds its state '
      'still waiting, s', value_range=(0.0, 10.0)),
    P('command_playout', True, 'paced mode: a stamped command acts at its '
      "state's stamp + the playout latency (the 90th percentile of the last second's "
      'state → arrival latencies, whole periods), not as soon as it arrives: a '
      'jitter buffer, so the latency the controller predicts over is the latency '
      'every on-time command gets; false = the newest command at the next step',
      read_only=True),
    P('lockstep_advance_when_idle', True, 'lockstep mode, when idle: advance '
      'one step with zero current (true) or only re-publish the state (false)'),
    P('model_file', '', "spine model YAML ('' = shipped "
      'config/spine_model.yaml)', read_only=True),
    P('torque_map_file', '', "coil-1 torque map CSV ('' = shipped "
      'config/torque_map_coil1.csv)', read_only=True),
    P('torque_map_coil2_file', '', "coil-2 torque map CSV, signed torque "
      "('' = mirror of coil 1)", read_only=True),
    *(P(item.name, item.default, item.description, value_range=item.value_range,
        read_only=True) for item in PLANT_FIELDS),
    P(INITIAL_POSITIONS, [0.0] * N_JOINTS, 'joint 1..5 angles at start and '
      'after ~/reset, deg from straight, each within ±joint range',
      value_range=(-90.0, 90.0), length=N_JOINTS),
)
"""sim_plant (``config/spine.yaml`` sets the shipped plant)."""
