"""How an episode went, the one vocabulary every evaluation speaks.

In-process evaluation (:func:`bilinear_aod.evaluate.evaluate`), the policy node's summary
(:class:`bilinear_aod.nodes.PolicyNode`), the episodes rebuilt from a bag
(:attr:`bilinear_aod.episodes.Episode.result`) and the truth of a synthetic bag
(:class:`bilinear_aod.episodes.SyntheticEpisode`) all give an episode as an
:class:`EpisodeOutcome`, and how it ended as an :class:`Outcome`. SR and APL over them come
from :func:`bilinear_aod.evaluate.rates`.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
from typing import Any

__all__ = ['COUNTED', 'OUTCOMES', 'Ended', 'EpisodeOutcome', 'Outcome']


class Outcome(enum.StrEnum):
    """How an episode ended; each value is the string reports and JSON carry."""

    SUCCESS = 'success'
    """END with success: every target identified."""
    FAILURE = 'failure'
    """END without success: the step budget ran out."""
    ABORTED = 'aborted'
    """ABORTED: cut short (restart, shutdown); not counted in SR, not trained on."""
    ERROR = 'error'
    """ERROR: could not go on (unknown scene, lost node); not counted, not trained on."""
    INCOMPLETE = 'incomplete'
    """No terminal event in the bag (cut short, or the bag starts or ends mid-episode); only
    an episode rebuilt from a bag has it."""


OUTCOMES: tuple[Outcome, ...] = (Outcome.SUCCESS, Outcome.FAILURE, Outcome.ERROR, Outcome.ABORTED)
"""How a played episode can end (every :class:`Outcome` but ``incomplete``), in the order of
the policy node's summary. A bag's counts (``bag info``,
:class:`~bilinear_aod.episodes.PolicyStats`) list every :class:`Outcome` in the enum's order
instead (two orders kept so that neither output changes)."""

COUNTED: tuple[Outcome, ...] = (Outcome.SUCCESS, Outcome.FAILURE)
"""The outcomes SR and APL are taken over (the episodes that ended with END)."""


class Ended:
    """``success`` and ``counted`` of anything with an :class:`Outcome` ``outcome``: the
    outcome of an evaluation or graph episode, and an episode rebuilt from a bag."""

    outcome: Outcome

    @property
    def success(self) -> bool:
        """Whether every target was identified within the action limit (a successful END)."""
        return self.outcome == Outcome.SUCCESS

    @property
    def counted(self) -> bool:
        """Whether it counts towards SR and APL (it ended with END)."""
        return self.outcome in COUNTED


@dataclass
class EpisodeOutcome(Ended):
    """One episode: where it started, the path it took and how it ended.

    ``outcome`` is made an :class:`Outcome` from its string; a value outside the vocabulary
    raises ``ValueError``. Sequences are made tuples of ints.
    """

    scene_id: str
    """Its scene."""
    start_view: int
    """Its start view index (-1 where unknown: a bag episode without its START)."""
    targets: tuple[int, ...]
    """Its target object ids."""
    outcome: Outcome
    """How it ended."""
    path_length: int
    """Actions taken."""
    views: tuple[int, ...] = ()
    """View indices visited, the start view first (an ERROR or ABORTED episode: the views
    served before it stopped)."""
    actions: tuple[int, ...] = ()
    """Action ids taken."""
    episode_id: str = ''
    """``<session>-<n>`` on the graph; empty for an in-process episode."""
    message: str = ''
    """Why an ERROR or ABORTED episode ended (the terminal event's text)."""

    def __post_init__(self) -> None:
        self.outcome = Outcome(self.outcome)
        self.targets = tuple(int(t) for t in self.targets)
        self.views = tuple(int(v) for v in self.views)
        self.actions = tuple(int(a) for a in self.actions)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form: every field (the outcome as its string) and ``success``.

        :return: the dict, sequences as lists.
        """
        return {
            'episode_id': self.episode_id,
            'scene_id': self.scene_id,
            'start_view': self.start_view,
            'targets': list(self.targets),
            'outcome': str(self.outcome),
            'success': self.success,
            'path_length': self.path_length,
            'views': list(self.views),
            'actions': list(self.actions),
            'message': self.message,
        }
