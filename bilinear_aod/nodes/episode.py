"""The state of the policy's running episode, and the latency figures of its summary.

:class:`RunningEpisode` is what the policy node knows about the episode in progress: the step
whose view it awaits, the view and detection that arrived for it, the targets found so far,
and the request's deadline. A finished episode is an
:class:`~bilinear_aod.outcome.EpisodeOutcome`, as evaluation in process gives it too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bilinear_aod.evaluate import EpisodePlan
from bilinear_aod.task import SceneTask

__all__ = ['RunningEpisode', 'percentiles']


@dataclass
class RunningEpisode:
    """The episode in progress."""

    plan: EpisodePlan
    """Its scene, targets, start view and seed."""
    episode_id: str
    """``<session>-<n>``."""
    task: SceneTask
    """Its scene's task (the moves, the oracle's truth)."""
    step: int = 0
    """The step whose view is awaited (or being handled)."""
    view: int = 0
    """The view the camera is at (after the last complete view)."""
    expected: int = 0
    """The index the awaited view must have."""
    found: int = 0
    """Bit mask of the targets identified so far."""
    views: list[int] = field(default_factory=list)
    """View indices visited (the awaited one last)."""
    actions: list[int] = field(default_factory=list)
    """Action ids taken."""
    viewpoint: Any = None
    """The awaited step's viewpoint, once here."""
    image: Any = None
    """The awaited step's image, once here."""
    detection: Any = None
    """The awaited step's detection, once here."""
    observation: Any = None
    """The awaited step's observation, once built (before the detection where the observation
    does not need it, so that the decision is computed while the detector works)."""
    deadline: float = 0.0
    """Monotonic time at which the awaited view is late."""
    retried: bool = False
    """Whether the awaited view was requested a second time."""
    requested_at: float = 0.0
    """When the awaited view was requested (monotonic)."""
    cycle_at: float = 0.0
    """When the last NextView (or the start ViewRequest) was published (monotonic)."""
    view_timed: bool = False
    """Whether the awaited view's round trip has been timed."""
    request_stamps: set[int] = field(default_factory=set)
    """Header stamps of the requests published for the awaited step (what an ERROR from the
    viewpoint server must answer)."""

    def identified(self) -> list[bool]:
        """Per target, whether it has been identified."""
        return [bool(self.found >> i & 1) for i in range(len(self.plan.targets))]

    def clear_step(self) -> None:
        """Forget what arrived for the awaited step (a new step, or a view that did not fit)."""
        self.viewpoint = self.image = self.detection = self.observation = None
        self.view_timed = False


def percentiles(values: list[float]) -> dict[str, float | int | None]:
    """``n``, ``p50``, ``p99`` and ``mean`` of some latencies (``None`` where there are none).

    :param values: seconds.
    :return: a JSON-ready dict.
    """
    if not values:
        return {'n': 0, 'p50': None, 'p99': None, 'mean': None}
    arr = np.asarray(values)
    return {
        'n': int(arr.size),
        'p50': float(np.percentile(arr, 50)),
        'p99': float(np.percentile(arr, 99)),
        'mean': float(arr.mean()),
    }
