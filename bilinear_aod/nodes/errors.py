"""The exceptions of the node logic."""

from __future__ import annotations

from bilinear_aod.errors import BilinearAodError

__all__ = ['MissingCheckpointError', 'NodeError', 'ParamError', 'SessionLockedError']


class NodeError(BilinearAodError):
    """Base class of the errors raised by :mod:`bilinear_aod.nodes`."""


class ParamError(NodeError):
    """A node parameter is unknown, of the wrong type, or has an impossible value.

    :param node: the node name.
    :param message: what is wrong and what to do.
    """

    def __init__(self, node: str, message: str) -> None:
        super().__init__(f'{node}: {message}')
        self.node = node


class SessionLockedError(NodeError):
    """Another live policy process holds the session journal this one was given.

    :param path: the journal file.
    """

    def __init__(self, path: object) -> None:
        super().__init__(
            f'another policy process is running with the session journal {path}; stop it, or '
            'give this one its own journal (parameter journal)'
        )
        self.path = path


class MissingCheckpointError(NodeError):
    """The shipped checkpoint is not in the package (it has not been trained yet).

    :param path: where it should be.
    """

    def __init__(self, path: object) -> None:
        super().__init__(
            f'no trained checkpoint at {path}: train the bilinear MAP policy into that folder '
            f'with `bilinear-aod train` (see `bilinear-aod train --help`; the run folder must '
            'hold checkpoint.pt and config.json), or pass another run folder (checkpoint '
            'parameter, demo --checkpoint), or run a baseline (behaviour oracle or random)'
        )
        self.path = path
