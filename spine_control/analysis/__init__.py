"""ROS-free analysis: the ``spine_analyze`` executable (:mod:`.analyze`: model, torque
requirement, current allocation), its ``report`` sub-command (:mod:`.report`: figures and
summary of a recorded run or of the model alone) and their figures (:mod:`.report_plots`,
:mod:`.plots`)."""
