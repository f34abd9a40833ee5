"""Episode logs: rosbag2-compatible MCAP bags, their integrity, and the episodes inside them.

- :class:`BagWriter` writes a bag folder (``metadata.yaml`` version 9 + one ``.mcap``) as
  Jazzy's rosbag2 writes it, chunk by chunk, so a crash loses at most the open chunk;
- :class:`BagReader` streams the messages of a bag (ours, Jazzy's, rosbags', ``mcap_ros2``'s)
  in flat memory, decoding them with the typestore of :mod:`bilinear_aod.interfaces`;
- :func:`check_bag` verifies structure, CRCs, indexes, summary and metadata and says what is
  damaged; :func:`salvage_bag` copies every intact chunk into a new bag;
- :func:`iter_episodes` / :func:`iter_transitions` rebuild episodes and
  (s, a, r, s', terminated, truncated) transitions from the graph's topics.
"""

from bilinear_aod.episodes.check import check_bag
from bilinear_aod.episodes.errors import (
    AmbiguousNamespaceError,
    BagDamageWarning,
    BagDecodeWarning,
    BagError,
    BagExistsError,
    BagNotFoundError,
    BagWriteError,
    CorruptBagError,
    NotABagError,
    SchemaMismatchError,
)
from bilinear_aod.episodes.metadata import BagMetadata, OfferedQos, TopicInfo, read_metadata
from bilinear_aod.episodes.reader import BagMessage, BagReader
from bilinear_aod.episodes.report import CheckReport, Problem
from bilinear_aod.episodes.salvage import SalvageResult, salvage_bag
from bilinear_aod.episodes.transitions import (
    Episode,
    EpisodeAssembler,
    EpisodeView,
    PolicyStats,
    Transition,
    bag_namespace,
    default_observation,
    episode_stats,
    episode_transitions,
    iter_episodes,
    iter_transitions,
)
from bilinear_aod.episodes.writer import BagWriter

__all__ = [
    'BagDamageWarning',
    'BagDecodeWarning',
    'AmbiguousNamespaceError',
    'BagError',
    'BagExistsError',
    'BagMessage',
    'BagMetadata',
    'BagNotFoundError',
    'BagReader',
    'BagWriteError',
    'BagWriter',
    'CheckReport',
    'CorruptBagError',
    'Episode',
    'EpisodeAssembler',
    'EpisodeView',
    'NotABagError',
    'PolicyStats',
    'Problem',
    'OfferedQos',
    'SalvageResult',
    'SchemaMismatchError',
    'TopicInfo',
    'Transition',
    'check_bag',
    'default_observation',
    'episode_stats',
    'episode_transitions',
    'bag_namespace',
    'iter_episodes',
    'iter_transitions',
    'read_metadata',
    'salvage_bag',
]
