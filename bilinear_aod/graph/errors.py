"""The exceptions of the DDS graph runner."""

from __future__ import annotations

from bilinear_aod.errors import BilinearAodError

__all__ = [
    'BusClosedError',
    'GraphError',
    'UnknownTopicError',
    'UnsupportedTypeError',
    'WireError',
]


class GraphError(BilinearAodError):
    """Base class of the errors raised by :mod:`bilinear_aod.graph`."""


class UnsupportedTypeError(GraphError):
    """A message type uses a construct that has no DDS mapping here."""

    def __init__(self, typename: str, field: str, what: str) -> None:
        super().__init__(
            f'{typename}.{field}: {what} cannot be put on the DDS wire by bilinear_aod.graph; '
            'change the .msg field to a supported type (see bilinear_aod.graph.types)'
        )
        self.typename = typename
        self.field = field


class UnknownTopicError(GraphError):
    """A topic name that is not in ``TOPICS`` was used without a type."""

    def __init__(self, topic: str, known: list[str]) -> None:
        super().__init__(
            f'topic {topic!r} is not in bilinear_aod.interfaces.TOPICS (known: '
            f'{", ".join(known)}); pass typename= to use a topic outside the graph'
        )
        self.topic = topic


class WireError(GraphError):
    """A payload could not be encoded or decoded as its topic's type."""

    def __init__(self, typename: str, detail: str) -> None:
        super().__init__(f'{typename}: {detail}')
        self.typename = typename


class BusClosedError(GraphError):
    """An operation was attempted on a closed :class:`~bilinear_aod.graph.dds.Bus`."""

    def __init__(self, what: str) -> None:
        super().__init__(f'cannot {what}: the bus is closed; create a new Bus')
