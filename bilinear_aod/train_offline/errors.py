"""The offline trainer's errors: bags that hold nothing to train on, or to select on."""

from __future__ import annotations

from bilinear_aod.errors import BilinearAodError

__all__ = ['HoldoutError', 'InconsistentBagsError', 'OfflineDataError']


class OfflineDataError(BilinearAodError):
    """The bags hold no usable transitions for the task."""


class HoldoutError(OfflineDataError):
    """The bags cannot be split into training and held-out episodes as asked."""


class InconsistentBagsError(OfflineDataError):
    """The bags disagree with each other, or with the task, about a scene's views."""
