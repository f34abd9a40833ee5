"""Offline DQN from recorded episode bags: the trainer, and model selection from the bags.

- :mod:`~bilinear_aod.train_offline.training` -- :func:`train_offline`: the replay buffer
  filled once from the bags' transitions, the updates, the logged metrics and the best copies;
- :mod:`~bilinear_aod.train_offline.selection` -- the held-out split of the recorded episodes
  (:func:`holdout_split`) and their rollouts on the recorded views (:class:`RecordedViews`,
  :class:`RecordedEnv`, :class:`BagSelection`), scored as :data:`BAG_SR`;
- :mod:`~bilinear_aod.train_offline.errors` -- bags with nothing to train or select on.
"""

from __future__ import annotations

from bilinear_aod.train_offline.errors import (
    HoldoutError,
    InconsistentBagsError,
    OfflineDataError,
)
from bilinear_aod.train_offline.selection import (
    BAG_SR,
    HOLDOUT_UNITS,
    BagSelection,
    EpisodeKey,
    RecordedEnv,
    RecordedViews,
    holdout_split,
)
from bilinear_aod.train_offline.training import (
    OfflineConfig,
    OfflineResult,
    bag_observation_fn,
    train_offline,
)

__all__ = [
    'BAG_SR',
    'HOLDOUT_UNITS',
    'BagSelection',
    'EpisodeKey',
    'HoldoutError',
    'InconsistentBagsError',
    'OfflineConfig',
    'OfflineDataError',
    'OfflineResult',
    'RecordedEnv',
    'RecordedViews',
    'bag_observation_fn',
    'holdout_split',
    'train_offline',
]
