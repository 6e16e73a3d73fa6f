"""Launch-free bringup of the spine graph (:mod:`.bringup`, the ``spine_bringup`` executable)
and the supervision of its child processes (:mod:`.process_group`)."""
