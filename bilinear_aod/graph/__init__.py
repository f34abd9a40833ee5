"""The ROS-free transport: Cyclone DDS, wire-compatible with ROS 2 Jazzy.

- :mod:`bilinear_aod.graph.types` -- the IdlStruct classes of every graph message, derived
  from the typestore (names and codec are :mod:`bilinear_aod.interfaces`');
- :mod:`bilinear_aod.graph.dds` -- :class:`Bus`, one participant that publishes and subscribes
  typestore message objects on ``rt/<namespace>/<topic>`` with ROS 2 QoS and type hashes;
- :mod:`bilinear_aod.graph.runner` -- one node's logic on a bus;
- :mod:`bilinear_aod.graph.launch` -- the graph as processes;
- :mod:`bilinear_aod.graph.idl` -- ROS-style IDL text of the same types, for ``fastddsgen``.
"""

from __future__ import annotations

from bilinear_aod.graph.dds import (
    Bus,
    DiscoveryRange,
    Publisher,
    Subscription,
    dds_qos,
    resolve_topic,
)
from bilinear_aod.graph.errors import BusClosedError, GraphError
from bilinear_aod.graph.types import from_idl, idl_struct, to_idl

__all__ = [
    'Bus',
    'BusClosedError',
    'DiscoveryRange',
    'GraphError',
    'Publisher',
    'Subscription',
    'dds_qos',
    'from_idl',
    'idl_struct',
    'resolve_topic',
    'to_idl',
]
