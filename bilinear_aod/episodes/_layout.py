"""Where a bag's files are: a folder with ``metadata.yaml`` and ``.mcap`` files, or a ``.mcap``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import re

from bilinear_aod.episodes.errors import BagNotFoundError, NotABagError
from bilinear_aod.episodes.metadata import METADATA_FILENAME, BagMetadata, read_metadata


@dataclass
class BagLayout:
    """The files of one bag."""

    path: Path
    """As given."""
    folder: Path | None
    """The bag folder, ``None`` for a bare ``.mcap``."""
    files: list[Path]
    """Its ``.mcap`` files in order."""
    metadata: BagMetadata | None = None
    """``metadata.yaml`` where the folder has a readable one."""
    notes: list[str] = field(default_factory=list)
    """What is odd about the layout (missing or unreadable metadata, missing files)."""
    missing_metadata: bool = False
    """A folder without ``metadata.yaml`` (a writer that did not finish)."""


def _natural(path: Path) -> tuple[object, ...]:
    return tuple(int(p) if p.isdigit() else p for p in re.split(r'(\d+)', path.name))


def resolve(path: str | Path) -> BagLayout:
    """Find a bag's files.

    :param path: a bag folder or a ``.mcap`` file.
    :return: the layout; problems with ``metadata.yaml`` are in ``notes``, not raised.
    :raises BagNotFoundError: where nothing is at ``path``.
    :raises NotABagError: where the folder holds no ``.mcap`` file.
    """
    path = Path(path)
    if not path.exists():
        raise BagNotFoundError(path)
    if path.is_file():
        if path.name == METADATA_FILENAME:
            return resolve(path.parent)
        return BagLayout(path=path, folder=None, files=[path])
    layout = BagLayout(path=path, folder=path, files=[])
    meta_path = path / METADATA_FILENAME
    if meta_path.is_file():
        try:
            layout.metadata = read_metadata(path)
        except (NotABagError, OSError, UnicodeDecodeError) as exc:
            layout.notes.append(str(exc))
    else:
        layout.missing_metadata = True
        layout.notes.append(
            f'{meta_path} is missing (the writer did not finish); reading the .mcap directly'
        )
    if layout.metadata is not None:
        if layout.metadata.storage_identifier not in ('mcap', ''):
            raise NotABagError(
                path,
                f'storage {layout.metadata.storage_identifier!r} is not supported, only mcap',
            )
        if layout.metadata.compression_mode:
            raise NotABagError(
                path,
                f'rosbag2 {layout.metadata.compression_mode} compression '
                f'({layout.metadata.compression_format}) is not supported; decompress it with '
                '`ros2 bag convert` first',
            )
        for rel in layout.metadata.relative_file_paths:
            file = path / rel
            if file.is_file():
                layout.files.append(file)
            else:
                layout.notes.append(f'{file} is listed in metadata.yaml but missing')
    if not layout.files:
        layout.files = sorted(path.glob('*.mcap'), key=_natural)
    if not layout.files:
        raise NotABagError(path, 'the folder holds no .mcap file')
    return layout
