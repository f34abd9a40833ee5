"""The exceptions of the DDS transport (message and topic errors are the interfaces')."""

from __future__ import annotations

from bilinear_aod.errors import BilinearAodError

__all__ = ['BusClosedError', 'GraphError']


class GraphError(BilinearAodError):
    """Base class of the errors raised by :mod:`bilinear_aod.graph`."""


class BusClosedError(GraphError):
    """An operation was attempted on a closed :class:`~bilinear_aod.graph.dds.Bus`."""

    def __init__(self, what: str) -> None:
        super().__init__(f'cannot {what}: the bus is closed; create a new Bus')
