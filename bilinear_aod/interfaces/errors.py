"""The exceptions of the message layer: types, payloads and topics that do not fit."""

from __future__ import annotations

from bilinear_aod.errors import BilinearAodError

__all__ = ['InterfaceError', 'UnknownTopicError', 'UnsupportedTypeError', 'WireError']


class InterfaceError(BilinearAodError):
    """Base class of the errors raised by :mod:`bilinear_aod.interfaces`."""


class UnsupportedTypeError(InterfaceError):
    """A message type uses a construct that has no wire mapping here."""

    def __init__(self, typename: str, field: str, what: str) -> None:
        super().__init__(
            f'{typename}.{field}: {what} cannot be put on the wire by bilinear_aod; change '
            'the .msg field to a supported type (see bilinear_aod.interfaces.codec)'
        )
        self.typename = typename
        self.field = field


class UnknownTopicError(InterfaceError):
    """A topic name that is not in ``TOPICS`` was used without a type.

    :param topic: the name as given.
    :param known: the relative names of the graph's topics.
    """

    def __init__(self, topic: str, known: list[str]) -> None:
        super().__init__(
            f'topic {topic!r} is not a topic of the graph (bilinear_aod.interfaces.TOPICS; '
            f'known: {", ".join(known)}) and its type is unknown: pass typename= to use a '
            'topic outside the graph'
        )
        self.topic = topic


class WireError(InterfaceError):
    """A payload could not be encoded or decoded as its topic's type."""

    def __init__(self, typename: str, detail: str) -> None:
        super().__init__(f'{typename}: {detail}')
        self.typename = typename
