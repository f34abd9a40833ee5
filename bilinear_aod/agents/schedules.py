"""Schedules of exploration and importance-sampling exponents, as pure functions of a counter.

A schedule holds no state: its value is a function of the episode (or step) count the agent
keeps, so a resumed run continues exactly where the checkpoint left off.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ['LinearSchedule']


@dataclass(frozen=True)
class LinearSchedule:
    """Goes linearly from ``start`` to ``end`` over ``duration`` counts, then stays at ``end``.

    ``value(0) == start`` and ``value(t) == end`` for ``t >= duration``; ``duration == 0``
    means ``end`` from the start.
    """

    start: float
    """Value at count 0."""
    end: float
    """Value from count ``duration`` on."""
    duration: int
    """Counts over which the value moves."""

    def __post_init__(self) -> None:
        """Check the duration.

        :raises ValueError: for a negative duration.
        """
        if self.duration < 0:
            raise ValueError(f'schedule duration must be non-negative, got {self.duration}')

    def value(self, t: int) -> float:
        """The value at a count.

        :param t: episodes (or steps) done so far, ``>= 0``.
        :return: the scheduled value.
        """
        if self.duration == 0 or t >= self.duration:
            return float(self.end)
        frac = max(t, 0) / self.duration
        return float(self.start + frac * (self.end - self.start))

    def __call__(self, t: int) -> float:
        """Same as :meth:`value`.

        :param t: the count.
        :return: the scheduled value.
        """
        return self.value(t)
