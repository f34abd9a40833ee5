"""The logic of the graph's four nodes, with no middleware in it.

- :class:`ViewpointServer` -- serves the requested view of a scene (``/aod/image`` +
  ``/aod/viewpoint``) from a :class:`~bilinear_aod.scenes.source.SceneSource`;
- :class:`DetectorNode` -- scores every annotated object of each served view
  (``/aod/detection``) with the detector stub;
- :class:`PolicyNode` -- runs a schedule of episodes and turns each view into a move
  (``/aod/view_request``, ``/aod/next_view``, ``/aod/episode``);
- :class:`EpisodeRecorder` -- writes every topic into a rosbag2 bag.

Each is a :class:`~bilinear_aod.nodes.base.NodeLogic` made from a typed parameter dataclass
and :class:`~bilinear_aod.nodes.base.Ports`; its handlers take typestore messages and publish
typestore messages. The Cyclone DDS runner (:mod:`bilinear_aod.graph.runner`) and the rclpy
package (``ros2_ws/src/bilinear_aod_ros``) are thin shells around them. :data:`NODES` maps the
names ``bilinear-aod node`` takes to the classes.
"""

from __future__ import annotations

from bilinear_aod.nodes.base import NodeLogic, Ports, RecordingPorts, Wiring, build_node, wire
from bilinear_aod.nodes.detector import DetectorNode, DetectorParams
from bilinear_aod.nodes.errors import (
    MissingCheckpointError,
    NodeError,
    ParamError,
    SessionLockedError,
)
from bilinear_aod.nodes.params import (
    ParamSpec,
    build_params,
    load_params_file,
    node_key_regex,
    param_specs,
    parse_assignments,
)
from bilinear_aod.nodes.policy import SHIPPED_CHECKPOINT, PolicyNode, PolicyParams
from bilinear_aod.nodes.recorder import EpisodeRecorder, RecorderParams
from bilinear_aod.nodes.viewpoint_server import ViewpointServer, ViewpointServerParams

__all__ = [
    'NODES',
    'SHIPPED_CHECKPOINT',
    'DetectorNode',
    'DetectorParams',
    'EpisodeRecorder',
    'MissingCheckpointError',
    'NodeError',
    'NodeLogic',
    'ParamError',
    'ParamSpec',
    'PolicyNode',
    'PolicyParams',
    'Ports',
    'RecorderParams',
    'RecordingPorts',
    'SessionLockedError',
    'ViewpointServer',
    'ViewpointServerParams',
    'Wiring',
    'build_node',
    'build_params',
    'load_params_file',
    'node_key_regex',
    'param_specs',
    'parse_assignments',
    'wire',
]

NODES: dict[str, type[NodeLogic]] = {
    'viewpoint-server': ViewpointServer,
    'policy': PolicyNode,
    'detector': DetectorNode,
    'recorder': EpisodeRecorder,
}
"""Node kinds as ``bilinear-aod node <kind>`` names them -> their logic classes."""
