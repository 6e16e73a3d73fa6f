"""ROS-free core of ``spine_viewer`` (the live Foxglove view of the graph).

:mod:`~spine_control.viewer.frames`: the link frames of the chain model for given joint
angles (forward kinematics); :mod:`~spine_control.viewer.payloads`: the newest-sample
downsampler and the plain payloads the viewer serves (tracking, coil currents, torques,
diagnostics as log lines and status). Nothing here imports rclpy or foxglove.
"""
