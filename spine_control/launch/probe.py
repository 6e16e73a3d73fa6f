"""Observers of the graph from this process: an rclpy node in a private context
(:func:`private_node`, also the demo's observer's) and the bringup's readiness probe
(:class:`GraphProbe`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from spine_control.launch.config import DEFAULT_NAMESPACE, NODE_MODULES


def private_node(node_name: str, namespace: str, domain_id: int | None = None) -> tuple[Any, Any]:
    """An rclpy node in a context of its own, for an observer beside the graph in this
    process: rclpy installs no signal handlers in it and the node serves no parameters.

    Args:
        node_name: the node's name.
        namespace: its namespace (the graph's).
        domain_id: ROS domain (``ROS_DOMAIN_ID`` of this process when ``None``).

    Returns:
        ``(context, node)``; the caller destroys the node and shuts the context down.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    init_kwargs: dict[str, Any] = {'context': context}
    if domain_id is not None:
        init_kwargs['domain_id'] = domain_id
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO, **init_kwargs)
    node = rclpy.create_node(
        node_name, namespace=namespace, context=context, start_parameter_services=False
    )
    return context, node


class GraphProbe:
    """An rclpy node in its own context that tells when the graph is up.

    Ready means: every expected node is in the ROS graph under the namespace and at least one
    ``joint_states`` message arrived (so the plant runs and its topics are matched).

    Args:
        namespace: the graph's namespace.
        nodes: node names to wait for.
        domain_id: ROS domain (``ROS_DOMAIN_ID`` of this process when ``None``).
    """

    def __init__(
        self,
        namespace: str = DEFAULT_NAMESPACE,
        nodes: Sequence[str] = tuple(NODE_MODULES),
        domain_id: int | None = None,
    ) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from spine_control.nodes.common import CONTROL_QOS

        self.namespace = namespace
        self.expected = tuple(nodes)
        self.context, self.node = private_node('spine_bringup_probe', namespace, domain_id)
        self.states_received = 0
        self._subscription = self.node.create_subscription(
            JointState, 'joint_states', self._on_state, CONTROL_QOS
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_state(self, _msg: object) -> None:
        self.states_received += 1

    def missing_nodes(self) -> list[str]:
        """Expected nodes not (yet) in the graph."""
        present = {
            (ns.rstrip('/') or '/', name) for name, ns in self.node.get_node_names_and_namespaces()
        }
        want = self.namespace.rstrip('/') or '/'
        return [name for name in self.expected if (want, name) not in present]

    def ready(self) -> bool:
        """Spin briefly; True once all nodes are present and a joint state arrived."""
        self.executor.spin_once(timeout_sec=0.01)
        return self.states_received > 0 and not self.missing_nodes()

    def close(self) -> None:
        """Destroy the node and shut the probe's context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
