"""The policy's session journal: the open episode on disk, locked while its process lives.

A policy writes the episode it is running to a small JSON file, at every step, and removes it
when the episode closes. The file is rewritten in place, one ``pwrite`` of the whole JSON text
padded with spaces to the longest text written so far, so that a process killed at any moment
leaves either the old or the new state and never a mix (JSON allows trailing whitespace). A
temporary file and a rename cost about 0.58 ms on the development machine's ext4 and the
in-place write 0.013 ms (2,000 writes each, on a loaded machine); a replay's throughput did
not move measurably with it there. The file is locked (``flock`` on a ``.lock``
beside it) for the life of the process, so that two live policies never share one journal; a
policy that finds a journal left behind by a dead session (``kill -9``) closes that episode
with ``ABORTED`` before its own first one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from bilinear_aod.nodes.errors import SessionLockedError

__all__ = ['SessionJournal']


class SessionJournal:
    """The journal file of one policy session, locked from construction to :meth:`release`.

    :param path: the journal file (its folder is created).
    :raises SessionLockedError: when another live process holds its lock.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        """The journal file."""
        self._lock_fd: int | None = _lock(path)
        self._fd: int | None = None
        self._width = 0

    def read(self) -> dict[str, Any] | None:
        """The state a previous session left, or ``None`` when there is none.

        :return: the state; an unreadable file gives ``{'episode_id': '', 'message': ...}``.
        """
        try:
            state = json.loads(self.path.read_text(encoding='utf-8'))
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {'episode_id': '', 'message': f'unreadable journal {self.path}'}
        return state if isinstance(state, dict) else None

    def write(self, state: dict[str, Any]) -> None:
        """Replace the journal's content with ``state``, in one write.

        :param state: a JSON-ready dict.
        """
        data = json.dumps(state).encode('utf-8')
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._width = 0
        self._width = max(self._width, len(data))
        os.pwrite(self._fd, data.ljust(self._width), 0)

    def clear(self) -> None:
        """Remove the journal (no episode open)."""
        self._close_file()
        self.path.unlink(missing_ok=True)

    def _close_file(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @property
    def locked(self) -> bool:
        """Whether this object still holds the lock."""
        return self._lock_fd is not None

    def release(self) -> None:
        """Release the lock (safe to call twice); the journal file stays as it is."""
        self._close_file()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None


def _lock(journal: Path) -> int:
    import fcntl

    journal.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(journal.with_name(journal.name + '.lock'), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise SessionLockedError(journal) from None
    return fd
