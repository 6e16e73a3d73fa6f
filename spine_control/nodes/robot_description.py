"""robot_description: publishes the spine's URDF on ``robot_description`` (README, 'Seeing
the spine live').

The URDF is :func:`spine_sim.urdf.build_urdf` of the model file (the geometry the MuJoCo
plant is built from, :class:`spine_sim.chain_model.ChainGeometry`), so with the shipped
``config/spine_model.yaml`` it is byte for byte ``urdf/spine.urdf``. It is published once,
as std_msgs/String, reliable and transient local (depth 1): what robot_state_publisher
publishes and what RViz's RobotModel display and robot_state_publisher's subscribers
expect, so a subscriber that starts later still gets it. The node then idles (no timer, no
subscription).
"""

from __future__ import annotations

from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from spine_control.core.parameter_spec import render_help
from spine_control.core.params import ConfigError, SpineParams, load_spine_params
from spine_control.nodes.executors import run_node
from spine_control.nodes.parameter_tables import ROBOT_DESCRIPTION
from spine_control.nodes.parameters import ParameterError, declare_table

NODE_NAME = 'robot_description'

DESCRIPTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""QoS of ``robot_description``: robot_state_publisher's (latched: reliable, transient local,
keep last 1)."""


def load_model(path: str) -> SpineParams:
    """The spine model of a ``model_file`` parameter ('' = the shipped one).

    Raises:
        ParameterError: naming ``model_file`` when the file is missing or invalid.
    """
    try:
        return load_spine_params(path or None)
    except ConfigError as error:
        raise ParameterError(f'model_file: {error}') from None


class RobotDescriptionNode(Node):
    """Publishes the URDF of the spine model once, latched (transient local).

    Parameters: :data:`~spine_control.nodes.parameter_tables.ROBOT_DESCRIPTION`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        from spine_sim.urdf import build_urdf

        declare_table(self, ROBOT_DESCRIPTION)
        params = load_model(str(self.get_parameter('model_file').value))
        self.urdf = build_urdf(params)
        self._publisher = self.create_publisher(String, 'robot_description', DESCRIPTION_QOS)
        self._publisher.publish(String(data=self.urdf))
        self.get_logger().info(
            f'published the URDF on {self._publisher.topic_name} ({len(self.urdf)} characters, '
            'transient local)')


HELP = """\
topics (relative; start with --ros-args -r __ns:=/spine):
  publishes   robot_description  std_msgs/String  the URDF (spine_sim.urdf of model_file),
                                 once, reliable + transient local (late subscribers get it)
""" + render_help(ROBOT_DESCRIPTION, 'parameters (read at start)')


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run spine_control robot_description``."""
    return run_node(RobotDescriptionNode, args,
                    'Publishes the spine URDF on robot_description (latched).', HELP)


if __name__ == '__main__':
    raise SystemExit(main())
