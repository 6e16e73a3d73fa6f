"""The main job (executable ``spine_demo``, :mod:`.cli`): the paper's experiment on the
simulated spine.

Brings the simulated graph up (:class:`~spine_control.launch.bringup.SpineGraph`; lockstep by
default, so the run is deterministic in simulated time and as fast as the graph runs), then
an in-process observer node performs Ku & Banerjee's Sec. IV experiment by publishing
``motion_command``: the 3 deg / 1 Hz in-phase swing, rest, then the π/3 phase-shifted
motion. It records ``joint_states``, ``joint_reference``, ``joint_torque_command``,
``coil_current_command`` (both JointStates stamped with the state they answer),
``coil_currents``, ``loop_latency`` and ``/diagnostics``, prints progress, and at the end a
summary per motion: per-joint RMS and peak tracking error after the start ramp (deg and % of
the amplitude; a motion that is all ramp, ``--cycles 2`` at the default one-period ramps, is
measured as a whole), peak coil currents, the plant's measured loop latency and which limits
were hit (3 A, 1.5 N·m, ±4.5 deg hard stop, stale input). The raw series go to
``output/demo_run.npz``.

Time. Every series is on the plant's clock: lockstep sim time starts at 0; in paced mode the
plant stamps wall time and the generator stamps its references with the wall clock too, so
the analysis compares them directly (and refuses, with the offset, references stamped seconds
away from the states received with them: two clocks).

The run is also recorded as a real rosbag2 bag (``--bag DIR``, default ``output/demo_bag``;
``--no-bag`` skips it): ``bag_recorder`` runs as one more child of the graph (same ROS
domain), records every ``/spine/*`` topic (``motion_command`` included) and
``/diagnostics``, stamped with ``/clock`` time when the graph runs on sim time. It starts once
the graph is up and before the first motion (the demo waits until the recorder receives the
graph's streams and listens to ``motion_command``), and is stopped with SIGINT after the last
rest, before the rest of the graph, so ``metadata.yaml`` is written. The demo then checks the
bag (metadata, ``motion_command`` count, no joint state missing against the observer over
the span both saw) and prints, per motion, the ``spine_analyze report BAG --window`` that
reproduces its tracking numbers from the bag. An existing DIR is refused, as
``ros2 bag record -o`` does, unless it is the default directory (the demo's own output,
replaced on every run like ``demo_run.npz``) or ``--replace-bag`` is given; a directory that
is not a bag is never deleted.

Exit status: 0 when the graph ran the experiment (1 with ``--strict`` if a target was
missed), 2 when the graph failed (a node died, did not come up, or stopped publishing), the
bag directory was refused, or the bag could not be recorded.
"""
