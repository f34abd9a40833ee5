"""The root of the project's exceptions.

Each area has one base class derived from :class:`BilinearAodError` (``SceneError``,
``CheckpointError``, ``BagError``, ``GraphError``...) with specific subclasses that build their
own messages. The command line reports any of them in one line and exits with status 2.
Impossible settings raise :class:`ValueError`; ``assert`` is for internal invariants only.
"""

from __future__ import annotations


class BilinearAodError(Exception):
    """Base class of every error this project raises on purpose."""
