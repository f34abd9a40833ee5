"""The errors of the bag code: one base class, :class:`BagError`, and specific subclasses.

Each subclass builds its message from what it was given, so that the message names the file,
the topic, the field or the byte offset, and says what to do about it.
"""

from __future__ import annotations

from pathlib import Path

from bilinear_aod.errors import BilinearAodError

__all__ = [
    'AmbiguousNamespaceError',
    'BagDamageWarning',
    'BagDecodeWarning',
    'BagError',
    'BagExistsError',
    'BagNotFoundError',
    'BagWriteError',
    'CorruptBagError',
    'NotABagError',
    'SchemaMismatchError',
]


class BagError(BilinearAodError):
    """Base class of every error raised while reading, writing or checking a bag."""


class BagNotFoundError(BagError):
    """The path names no bag folder and no ``.mcap`` file."""

    def __init__(self, path: str | Path, detail: str = '') -> None:
        self.path = Path(path)
        text = f'no bag at {self.path}'
        text += f': {detail}' if detail else ''
        super().__init__(
            text + '; give a bag folder (with metadata.yaml and a .mcap) or a .mcap file'
        )


class NotABagError(BagError):
    """The file exists but is not an MCAP file, or the folder holds no usable ``.mcap``."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f'{self.path} is not a readable MCAP bag: {reason}')


class BagExistsError(BagError):
    """The writer or salvage target exists already; bags are never overwritten."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        super().__init__(
            f'{self.path} exists already; bags are never overwritten, choose a new path '
            'or remove it first'
        )


class BagWriteError(BagError):
    """A message or topic the writer cannot write as given."""


class CorruptBagError(BagError):
    """The bag is damaged: truncated, a CRC that does not match, records that do not parse.

    :param path: the ``.mcap`` file.
    :param problem: what is wrong, as the checker words it.
    :param offset: byte offset of the damaged record, where known.
    :param chunk: number of the damaged chunk in file order (0 = first), where known.
    """

    def __init__(
        self,
        path: str | Path,
        problem: str,
        *,
        offset: int | None = None,
        chunk: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.problem = problem
        self.offset = offset
        self.chunk = chunk
        where = []
        if chunk is not None:
            where.append(f'chunk #{chunk}')
        if offset is not None:
            where.append(f'offset {offset}')
        at = f' ({", ".join(where)})' if where else ''
        super().__init__(
            f'{self.path} is damaged{at}: {problem}; run `bilinear-aod bag check {self.path}` '
            'to see what is recoverable and `--salvage OUT` to copy it into a new bag'
        )


class AmbiguousNamespaceError(BagError):
    """A bag holds the episodes of graphs under several namespaces, and none was named."""

    def __init__(self, path: str | Path, namespaces: list[str]) -> None:
        self.namespaces = namespaces
        super().__init__(
            f'{path}: episodes were recorded under several namespaces ({", ".join(namespaces)}); '
            'name the one to read (namespace=, or --namespace on the command line)'
        )


class SchemaMismatchError(BagError):
    """A topic's schema in the bag disagrees with our ``.msg`` definition of its type.

    :param path: the bag file.
    :param topic: the topic whose schema differs.
    :param typename: its type.
    :param differences: one line per difference, e.g. ``NextView.step: uint32 here, int32 in
        the bag``.
    """

    def __init__(
        self, path: str | Path, topic: str, typename: str, differences: list[str]
    ) -> None:
        self.path = Path(path)
        self.topic = topic
        self.typename = typename
        self.differences = list(differences)
        super().__init__(
            f'{self.path}: topic {topic} ({typename}) was recorded with a different definition '
            f'than bilinear_aod_interfaces has now: {"; ".join(self.differences)}. Read it '
            'with raw=True, or with the version of the .msg files it was recorded with'
        )


class BagDamageWarning(UserWarning):
    """A damaged part of a bag was skipped while reading it (the rest was read)."""


class BagDecodeWarning(UserWarning):
    """A topic that cannot be decoded (no schema, not CDR, an unparsable schema) is read raw."""
