"""Where the project keeps data by default."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ['DEFAULT_DATA_HELP', 'default_data_dir', 'repo_root']

DATA_ENV = 'BILINEAR_AOD_DATA'
"""Environment variable naming the default dataset folder."""


DEFAULT_DATA_HELP = (
    'data/synth in the source checkout, else ~/.cache/bilinear_aod/synth; '
    '$BILINEAR_AOD_DATA overrides'
)
"""How help texts name the default dataset folder (no machine-specific path)."""


def repo_root() -> Path | None:
    """The source checkout this package runs from, if any.

    :return: the folder with ``pyproject.toml``, or ``None`` for an installed package.
    """
    root = Path(__file__).resolve().parent.parent
    return root if (root / 'pyproject.toml').is_file() else None


def default_data_dir() -> Path:
    """The default synthetic dataset folder.

    ``$BILINEAR_AOD_DATA`` when set; else ``data/synth`` in the source checkout; else
    ``~/.cache/bilinear_aod/synth``.

    :return: the folder (it may not exist yet).
    """
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    root = repo_root()
    if root is not None:
        return root / 'data' / 'synth'
    return Path.home() / '.cache' / 'bilinear_aod' / 'synth'
