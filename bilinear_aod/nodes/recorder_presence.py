"""The policy's watch on the recorder: episodes run only while one records them.

With ``require_recorder``, a policy runs episodes only while a recorder is matched on
``/aod/episode`` and acknowledges their events. It waits for one before its first episode and
pauses (it does not fail) when the recorder disappears; the finished episodes count only once
a confirmation (once ``recorder_confirm_every`` episodes and ``recorder_confirm_period_s``
seconds have passed since the last, and after the last episode of the schedule) finds their
events acknowledged, and run again when it does not. A confirmation blocks until
the recorder acknowledges, about one DDS heartbeat period; a killed recorder stays matched
until its lease expires, so it is the acknowledgement that finds it gone.

:class:`RecorderPresence` answers the questions (is a recorder matched, has it acknowledged,
is a confirmation due and has it passed) and keeps the count and duration of the pauses; the
node (:mod:`bilinear_aod.nodes.policy`) acts on the answers: it pauses, closes the episode in
flight ``ABORTED``, and runs the unconfirmed episodes again.
"""

from __future__ import annotations

from bilinear_aod.nodes.base import Ports

__all__ = ['RecorderPresence']


class RecorderPresence:
    """Whether the recorder is there, and the episodes it has not yet confirmed.

    :param ports: the policy's ports (``matched`` and ``acked`` on its ``episode`` writer).
    :param required: ``require_recorder``; ``False``: every question answers yes.
    :param ack_timeout_s: seconds the recorder has to acknowledge at a confirmation.
    :param confirm_every: finished episodes between two confirmations, at least.
    :param confirm_period_s: seconds between two confirmations, at least (0: none).
    """

    def __init__(
        self,
        ports: Ports,
        *,
        required: bool,
        ack_timeout_s: float,
        confirm_every: int,
        confirm_period_s: float = 0.0,
    ) -> None:
        self.ports = ports
        self.required = required
        """Whether episodes run only while a recorder is there."""
        self.ack_timeout_s = ack_timeout_s
        self.confirm_every = confirm_every
        self.confirm_period_s = confirm_period_s
        self.confirmations = 0
        """Confirmations made (each one heartbeat round of waiting)."""
        self._confirmed_at: float | None = None
        self.unconfirmed = 0
        """Finished episodes (the last ones) whose events the recorder may lack."""
        self.pauses = 0
        """Times the policy paused for want of a recorder."""
        self.paused_s = 0.0
        """Seconds spent paused for want of a recorder."""
        self._paused_at: float | None = None

    def matched(self) -> bool:
        """Whether a recorder is matched on ``episode`` (always, where none is required)."""
        return not self.required or self.ports.matched('pub', 'episode') >= 1

    def present(self, ack_timeout_s: float = 0.0) -> bool:
        """Whether a recorder is matched on ``episode`` and has acknowledged what was sent.

        :param ack_timeout_s: seconds to wait for the acknowledgement (0: ask only).
        """
        if not self.required:
            return True
        if self.ports.matched('pub', 'episode') < 1:
            return False
        return self.ports.acked('episode', ack_timeout_s)

    def episode_finished(self, last: bool) -> bool:
        """Count a finished episode as unconfirmed, and confirm when a confirmation is due.

        :param last: whether it was the last episode of the schedule (always confirmed).
        :return: ``False`` when the confirmation found the recorder gone: the caller pauses
            (:meth:`pause`), and the unconfirmed episodes run again.
        """
        if not self.required:
            return True
        now = self.ports.monotonic()
        if self._confirmed_at is None:  # the period runs from the first episode's end
            self._confirmed_at = now
        self.unconfirmed += 1
        due = self.unconfirmed >= self.confirm_every
        if last or (due and now - self._confirmed_at >= self.confirm_period_s):
            return self._confirm()
        return True

    def _confirm(self) -> bool:
        """Whether the recorder acknowledged every event so far (then none is unconfirmed)."""
        self.confirmations += 1
        if self.unconfirmed and not self.present(self.ack_timeout_s):
            return False
        self.unconfirmed = 0
        self._confirmed_at = self.ports.monotonic()
        return True

    def pause(self) -> int:
        """Start a pause: count it, start its clock, and forget the unconfirmed episodes.

        :return: how many finished episodes were unconfirmed (the caller runs them again).
        """
        n, self.unconfirmed = self.unconfirmed, 0
        self.pauses += 1
        self._paused_at = self.ports.monotonic()
        return n

    def resume(self, now: float) -> None:
        """End the pause (a recorder is back).

        :param now: the monotonic time it ends at.
        """
        self.paused_s += now - (self._paused_at or now)
        self._paused_at = None
