# Copyright 2026 bilinear_aod developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The rclpy shell around a ``bilinear_aod.nodes`` logic class, shared by the four nodes.

:class:`LogicNode` declares one ROS parameter per field of the logic's parameter dataclass
(its default, and its docstring as the ``ParameterDescriptor`` description), builds the
dataclass from the values and the logic with ``bilinear_aod.nodes.build_node``, creates the
subscriptions and publishers its wiring asks for (``raw=True`` for the recorder, which wants
the CDR bytes; raw too for a node with input bounds, which are checked on the CDR bytes before
``rclpy.serialization.deserialize_message``), converts messages with
:mod:`bilinear_aod_ros.convert`, hands each subscription's ``message_lost`` QoS event to the
logic's ``on_transport_loss``, calls the logic's ``flush`` after each message and its ``tick``
from a timer. :func:`main` is the Jazzy ``main()``.
"""

import functools
import signal

from bilinear_aod.interfaces import NAMESPACE, QOS_DEPTH
from bilinear_aod.interfaces import topic as topic_spec
from bilinear_aod.nodes import Ports, build_node
from bilinear_aod.nodes.params import build_params, param_specs
from bilinear_aod_ros.convert import from_ros, ros_class, to_ros
from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions

__all__ = ['LogicNode', 'main']


class LogicNode(Node):
    """A ROS 2 node that runs one node logic class of ``bilinear_aod.nodes``."""

    def __init__(self, logic_cls):
        # /aod unless remapped (ros2 run ... --ros-args -r __ns:=/robot, or launch's namespace)
        super().__init__(logic_cls.NAME, namespace=NAMESPACE)
        values = {}
        for spec in param_specs(logic_cls.PARAMS):
            descriptor = ParameterDescriptor(description=spec.description)
            self.declare_parameter(spec.name, spec.default, descriptor)
            values[spec.name] = self.get_parameter(spec.name).value
        params = build_params(logic_cls.PARAMS, values, self.get_name())
        self._publishers_by_topic = {}
        self._subscribed = set()
        ports = Ports(
            publish=self._publish,
            log=self.get_logger(),
            now_ns=lambda: self.get_clock().now().nanoseconds,
            matched=self._matched,
            namespace=self.get_namespace(),
            acked=self._acked,
        )
        self.wiring = build_node(logic_cls, params, ports)
        self.logic = self.wiring.node
        self.wiring.connect(self._subscribe, self._advertise)
        self.create_timer(logic_cls.tick_period_s, self._tick)

    def _subscribe(self, name, handler):
        typename = topic_spec(name).typename
        # a node with input bounds takes the CDR bytes: their size is checked before decoding
        raw = self.wiring.raw or self.logic.guard is not None
        callback = functools.partial(self._deliver, name, typename, handler)
        depth = self.wiring.subscription_depth
        # rmw reports DDS SAMPLE_LOST as message_lost (rmw has no SAMPLE_REJECTED event)
        events = SubscriptionEventCallbacks(
            message_lost=lambda info: self.logic.on_transport_loss(
                name, 'sample_lost', info.total_count_change
            )
        )
        self.create_subscription(
            ros_class(typename), name, callback, depth, raw=raw, event_callbacks=events
        )
        self._subscribed.add(name)

    def _deliver(self, name, typename, handler, msg):
        logic = self.logic
        if self.wiring.raw:
            handler(msg)
        elif logic.guard is None:
            handler(from_ros(msg, typename))
        elif logic.accepts_payload(name, len(msg)):
            try:
                decoded = deserialize_message(msg, ros_class(typename))
            except Exception as exc:  # noqa: B902 - rclpy raises several kinds
                logic.undecodable(name, exc)
            else:
                handler(from_ros(decoded, typename))
        logic.flush()

    def _advertise(self, name):
        self._publishers_by_topic[name] = self.create_publisher(
            ros_class(topic_spec(name).typename), name, QOS_DEPTH
        )

    def _publish(self, name, msg):
        self._publishers_by_topic[name].publish(to_ros(msg, topic_spec(name).typename))

    def _matched(self, kind, name):
        if kind == 'pub':
            # the readers matched with this writer now (the recorder's presence); rcl counts
            # the node's own reader of the topic too
            pub = self._publishers_by_topic.get(name)
            return 0 if pub is None else pub.get_subscription_count() - (name in self._subscribed)
        infos = self.get_publishers_info_by_topic(self.resolve_topic_name(name))
        me = (self.get_name(), self.get_namespace())
        return sum((i.node_name, i.node_namespace) != me for i in infos)

    def _acked(self, name, timeout_s):
        pub = self._publishers_by_topic.get(name)
        return pub is not None and pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def _tick(self):
        self.logic.tick()
        if self.wiring.done:
            self.context.try_shutdown()  # rclpy.spin then raises ExternalShutdownException

    def close(self):
        """Close the logic (ABORTED for an open episode, finish the bag) while ROS is up."""
        self.logic.close()


def main(logic_cls, args=None):
    """Run one logic class as a ROS 2 node until Ctrl-C, SIGTERM or the end of its work."""
    # rclpy's own handlers would shut the context down before the policy could publish
    # ABORTED for an open episode: let Ctrl-C and SIGTERM raise KeyboardInterrupt instead.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    node = None
    try:
        node = LogicNode(logic_cls)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.close()
            except Exception as exc:  # noqa: B902 - e.g. publishing after an external shutdown
                node.get_logger().error(f'closing {node.get_name()} failed: {exc}')
            node.destroy_node()
        rclpy.try_shutdown()
