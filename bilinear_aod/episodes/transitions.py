"""Rebuild episodes and (s, a, r, s', terminated, truncated) transitions from a recorded bag.

The protocol on the graph (DESIGN section 3), for one episode ``E``::

    /aod/episode    START  step 0, view_index = start view, scene, targets, policy
    /aod/image + /aod/viewpoint   the view for (E, 0); same header stamp, the viewpoint
                                  names the episode and the step
    /aod/detection  for (E, 0)
    /aod/next_view  step k+1: current_index, action_id, requested_index
    /aod/image + /aod/viewpoint + /aod/detection   the view for (E, k+1)
    /aod/episode    STEP   step k+1: action_id, reward, identified flags
    ...
    /aod/episode    END    success, path_length      (or ERROR / ABORTED at any point)

The recorder logs at receive time, so messages of one step may arrive in any order and
episodes may interleave. :class:`EpisodeAssembler` keeps one builder per open episode, ties
each image to its viewpoint by header stamp, and yields an episode as soon as it is complete
(or, if parts are missing, once ``reorder_window_ns`` of log time has passed after its last
event). ERROR and ABORTED episodes are yielded but are neither trained on nor counted in SR.
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bilinear_aod.episodes.errors import AmbiguousNamespaceError
from bilinear_aod.episodes.reader import BagMessage, BagReader
from bilinear_aod.evaluate import Rates, rates
from bilinear_aod.interfaces import NAMESPACE
from bilinear_aod.interfaces.messages import (
    ABORTED,
    END,
    EPISODE_EVENT,
    ERROR,
    START,
    STEP,
    image_array,
)
from bilinear_aod.outcome import Ended, EpisodeOutcome, Outcome

__all__ = [
    'DEFAULT_REORDER_WINDOW_NS',
    'Episode',
    'EpisodeAssembler',
    'bag_namespace',
    'EpisodeView',
    'PolicyStats',
    'Transition',
    'default_observation',
    'episode_stats',
    'episode_transitions',
    'iter_episodes',
    'iter_transitions',
]

DEFAULT_REORDER_WINDOW_NS = 2_000_000_000
"""How long (log time) to wait for the late parts of an ended episode before giving up."""

DEFAULT_STALE_NS = 120_000_000_000
"""An episode with no message for this long (log time) is closed as incomplete."""


@dataclass
class EpisodeView:
    """One view of an episode: what the camera saw at one step."""

    step: int
    """0 for the start view, k for the view reached by the k-th action."""
    view_index: int = -1
    """Index on the 7 x 18 grid."""
    stamp_ns: int = 0
    """Header stamp shared by the image and its viewpoint."""
    image: np.ndarray | None = None
    """H x W x 3 uint8 RGB, ``None`` where the image was not recorded or not read."""
    viewpoint: Any = None
    """The ``Viewpoint`` message."""
    detection: Any = None
    """The ``Detection`` message."""


@dataclass
class Episode(Ended):
    """One episode, rebuilt from the bag."""

    episode_id: str
    """``<session>-<n>``."""
    scene_id: str = ''
    """Its scene (from START, or the terminal event without one)."""
    target_ids: tuple[int, ...] = ()
    """Its target object ids."""
    start_view: int = -1
    """The view index its START names (-1 without a START)."""
    policy: str = ''
    """Name of the behaviour policy (``bilinear``, ``random``, ``oracle``...)."""
    views: list[EpisodeView] = field(default_factory=list)
    """``views[k]`` is the view at step k, k = 0..path_length."""
    actions: list[int] = field(default_factory=list)
    """``actions[k]`` took the camera from view k to view k+1."""
    rewards: list[float] = field(default_factory=list)
    """``rewards[k]`` was received for ``actions[k]``."""
    next_views: list[Any] = field(default_factory=list)
    """The ``NextView`` messages, in step order (Q-values included)."""
    identified: list[tuple[bool, ...]] = field(default_factory=list)
    """Per STEP event, which targets had been identified so far."""
    path_length: int = 0
    """Actions taken: the END event's count, else the last step recorded."""
    outcome: Outcome = Outcome.INCOMPLETE
    """How it ended."""
    message: str = ''
    """The END/ERROR/ABORTED event's message text."""
    start_time_ns: int = 0
    """Log time of its first message."""
    end_time_ns: int = 0
    """Log time of its terminal event (or last message)."""
    problems: list[str] = field(default_factory=list)
    """What is missing or inconsistent; an episode with problems is not trained on."""
    ignored_events: list[str] = field(default_factory=list)
    """Events recorded for it that were not part of it: an ERROR the episode went on after
    (forged, or another node's), ignored in its outcome."""

    @property
    def trainable(self) -> bool:
        """Whether it may be used for training: ended with END, nothing missing."""
        return self.counted and not self.problems

    @property
    def view_indices(self) -> list[int]:
        """The path on the grid, start view first."""
        return [v.view_index for v in self.views]

    @property
    def result(self) -> EpisodeOutcome:
        """How it went, in the vocabulary of evaluation and the policy node's summary.

        Its views are the views rebuilt (none for an episode read with ``events_only``).
        """
        return EpisodeOutcome(
            self.scene_id,
            self.start_view,
            self.target_ids,
            self.outcome,
            self.path_length,
            tuple(self.view_indices),
            tuple(self.actions),
            episode_id=self.episode_id,
            message=self.message,
        )


class Transition(NamedTuple):
    """One (s, a, r, s', terminated, truncated) tuple, and where it came from."""

    obs: np.ndarray
    action: int
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    episode_id: str
    step: int
    """k: the transition from view k to view k+1."""


def default_observation(image: np.ndarray, detection: Any, episode: Episode) -> np.ndarray:
    """The default state: the image resized to 64 x 64 (``cv2.INTER_AREA``), channel first.

    :param image: H x W x 3 uint8.
    :param detection: the view's ``Detection`` (unused here).
    :param episode: the episode (unused here).
    :return: 3 x 64 x 64 uint8.
    """
    import cv2

    del detection, episode
    small = cv2.resize(image, (64, 64), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(small.transpose(2, 0, 1))


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@dataclass
class _Builder:
    episode_id: str
    first_ns: int
    last_ns: int = 0
    start: Any = None
    terminal: Any = None
    terminal_ns: int = 0
    steps: dict[int, Any] = field(default_factory=dict)
    next_views: dict[int, Any] = field(default_factory=dict)
    views: dict[int, EpisodeView] = field(default_factory=dict)
    detections: dict[int, Any] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    def view(self, step: int) -> EpisodeView:
        return self.views.setdefault(step, EpisodeView(step))

    def complete(self, need_images: bool, events_only: bool) -> bool:
        if self.terminal is None:
            return False
        if self.terminal.event != END:
            # Complete once the reorder window passed with nothing after it: an ERROR the
            # episode goes on after was not its end (a forged or foreign event).
            return False
        if events_only:
            return True
        n = int(self.terminal.path_length)
        if self.start is None or any(k not in self.steps for k in range(1, n + 1)):
            return False
        if any(k not in self.next_views for k in range(1, n + 1)):
            return False
        for k in range(n + 1):
            v = self.views.get(k)
            if v is None or v.viewpoint is None or k not in self.detections:
                return False
            if need_images and v.image is None:
                return False
        return True


class EpisodeAssembler:
    """Turns a stream of bag messages into episodes, yielding each one when it completes.

    Feed it messages in log-time order with :meth:`add`; call :meth:`finish` at the end.

    :param namespace: the graph's namespace (topics ``<namespace>/episode`` etc.).
    :param images: keep the images (``False``: only viewpoints and detections, to save
        memory when only paths and outcomes are wanted).
    :param events_only: build episodes from ``/aod/episode`` alone (outcomes, SR, APL);
        views are then not expected.
    :param reorder_window_ns: log time to wait for missing parts of an ended episode.
    :param stale_ns: log time after which an episode with no new message is closed as
        incomplete.
    """

    def __init__(
        self,
        *,
        namespace: str = NAMESPACE,
        images: bool = True,
        events_only: bool = False,
        reorder_window_ns: int = DEFAULT_REORDER_WINDOW_NS,
        stale_ns: int = DEFAULT_STALE_NS,
    ) -> None:
        if reorder_window_ns < 0 or stale_ns <= 0:
            raise ValueError('reorder_window_ns must be >= 0 and stale_ns > 0')
        ns = namespace.rstrip('/')
        self._topic = {
            f'{ns}/episode': self._on_event,
            f'{ns}/next_view': self._on_next_view,
            f'{ns}/viewpoint': self._on_viewpoint,
            f'{ns}/image': self._on_image,
            f'{ns}/detection': self._on_detection,
        }
        self._images = images and not events_only
        self._events_only = events_only
        self._window = reorder_window_ns
        self._stale = stale_ns
        self._open: OrderedDict[str, _Builder] = OrderedDict()
        self._closed: OrderedDict[str, None] = OrderedDict()
        self._owner: dict[int, tuple[str, int]] = {}
        """image stamp -> (episode id, step), from viewpoints still waiting for their image"""
        self._pending_images: OrderedDict[int, tuple[int, Any]] = OrderedDict()
        """image stamp -> (log time, Image), images still waiting for their viewpoint"""
        self._now = 0
        self.late_messages = 0
        """Messages for episodes already yielded (arrived after the reorder window)."""
        self.unmatched_images = 0
        """Images dropped because no viewpoint with their stamp arrived in time."""

    @property
    def topics(self) -> list[str]:
        """The topics it reads (all of them, or only the episode topic with events_only)."""
        names = list(self._topic)
        if self._events_only:
            return names[:1]
        return names if self._images else [n for n in names if not n.endswith('/image')]

    def add(self, message: BagMessage) -> list[Episode]:
        """Take one message.

        :param message: a decoded message (``raw=False``); other topics are ignored.
        :return: the episodes completed by it (or by the log time it advances), maybe none.
        """
        handler = self._topic.get(message.topic)
        self._now = max(self._now, message.log_time)
        if handler is not None and message.msg is not None and message.topic in self.topics:
            handler(message.msg, message.log_time)
            return self._ready() + self._expire()
        return self._expire()

    def finish(self) -> list[Episode]:
        """Close every episode still open (end of the bag).

        :return: them, in the order they started.
        """
        out = [self._build(b) for b in list(self._open.values())]
        self._open.clear()
        self._owner.clear()
        self._pending_images.clear()
        return out

    # -- per topic ---------------------------------------------------------------------------

    def _builder(self, episode_id: str, log_time: int) -> _Builder | None:
        if episode_id in self._closed:
            self.late_messages += 1
            return None
        b = self._open.get(episode_id)
        if b is None:
            b = self._open[episode_id] = _Builder(episode_id, log_time)
        b.last_ns = max(b.last_ns, log_time)
        return b

    def _on_event(self, msg: Any, log_time: int) -> None:
        b = self._builder(msg.episode_id, log_time)
        if b is None:
            return
        event = int(msg.event)
        if event == START:
            if b.start is not None:
                b.problems.append('two START events')
            b.start = msg
        elif event == STEP:
            step = int(msg.step)
            self._supersede_error(b, step)
            if step in b.steps:
                b.problems.append(f'two STEP events for step {step}')
            b.steps.setdefault(step, msg)
        elif event in (END, ERROR, ABORTED):
            if event != ERROR:
                self._supersede_error(b, None)
            if b.terminal is not None:
                b.problems.append('two terminal events')
            else:
                b.terminal = msg
                b.terminal_ns = log_time
        else:
            b.problems.append(f'unknown event {event} at log time {log_time}')

    @staticmethod
    def _supersede_error(b: _Builder, step: int | None) -> None:
        """The episode goes on (a later step, or its END): an ERROR before was not its end."""
        t = b.terminal
        if t is None or int(t.event) != ERROR or (step is not None and step <= int(t.step)):
            return
        b.ignored.append(
            f'an ERROR event at step {int(t.step)} (log time {b.terminal_ns}) that the episode '
            f'went on after, so not its end (forged, or from another node): {t.message[:200]!r}'
        )
        b.terminal = None

    def _on_next_view(self, msg: Any, log_time: int) -> None:
        b = self._builder(msg.episode_id, log_time)
        if b is not None:
            step = int(msg.step)
            self._supersede_error(b, step)
            if step in b.next_views:
                b.problems.append(f'two NextView messages for step {step}')
            b.next_views.setdefault(step, msg)

    def _on_viewpoint(self, msg: Any, log_time: int) -> None:
        if not msg.episode_id:
            return  # a teleoperation view, part of no episode
        b = self._builder(msg.episode_id, log_time)
        if b is None:
            return
        step = int(msg.step)
        view = b.view(step)
        if view.viewpoint is not None:
            b.problems.append(f'two views served for step {step}')
            return
        view.viewpoint = msg
        view.view_index = int(msg.index)
        view.stamp_ns = _stamp(msg)
        if self._images:
            pending = self._pending_images.pop(view.stamp_ns, None)
            if pending is not None:
                self._attach(b, view, pending[1])
            else:
                self._owner[view.stamp_ns] = (b.episode_id, step)

    def _on_image(self, msg: Any, log_time: int) -> None:
        stamp = _stamp(msg)
        owner = self._owner.pop(stamp, None)
        if owner is None:
            self._pending_images[stamp] = (log_time, msg)
            return
        b = self._open.get(owner[0])
        if b is not None:
            b.last_ns = max(b.last_ns, log_time)
            self._attach(b, b.view(owner[1]), msg)

    def _attach(self, b: _Builder, view: EpisodeView, msg: Any) -> None:
        try:
            view.image = image_array(msg)
        except ValueError as exc:
            b.problems.append(f'step {view.step}: {exc}')

    def _on_detection(self, msg: Any, log_time: int) -> None:
        if not msg.episode_id:
            return
        b = self._builder(msg.episode_id, log_time)
        if b is not None:
            step = int(msg.step)
            if step in b.detections:
                b.problems.append(f'two detections for step {step}')
            b.detections.setdefault(step, msg)

    # -- completion -------------------------------------------------------------------------

    def _ready(self) -> list[Episode]:
        done = [b for b in self._open.values() if b.complete(self._images, self._events_only)]
        return [self._close(b) for b in done]

    def _expire(self) -> list[Episode]:
        now = self._now
        out = []
        for b in list(self._open.values()):
            if b.terminal is not None and now - b.terminal_ns > self._window:
                out.append(self._close(b))
            elif b.terminal is None and now - b.last_ns > self._stale:
                b.problems.append(
                    f'no message for {(now - b.last_ns) / 1e9:.0f} s of log time and no END'
                )
                out.append(self._close(b))
        while self._pending_images:
            stamp, (log_time, _) = next(iter(self._pending_images.items()))
            if now - log_time <= self._window:
                break
            del self._pending_images[stamp]
            self.unmatched_images += 1
        return out

    def _close(self, b: _Builder) -> Episode:
        del self._open[b.episode_id]
        self._closed[b.episode_id] = None
        while len(self._closed) > 10_000:
            self._closed.popitem(last=False)
        for view in b.views.values():
            if self._owner.get(view.stamp_ns, ('',))[0] == b.episode_id:
                del self._owner[view.stamp_ns]
        return self._build(b)

    def _build(self, b: _Builder) -> Episode:
        ep = Episode(b.episode_id, start_time_ns=b.first_ns, end_time_ns=b.last_ns)
        ep.problems = list(b.problems)
        ep.ignored_events = list(b.ignored)
        head = b.start if b.start is not None else b.terminal
        if b.start is None:
            ep.problems.append('no START event (the bag starts in the middle of the episode)')
        if head is not None:
            ep.scene_id = head.scene_id
            ep.target_ids = tuple(int(t) for t in head.target_ids)
            ep.policy = head.policy
        if b.start is not None:
            ep.start_view = int(b.start.view_index)
        term = b.terminal
        if term is None:
            ep.outcome = Outcome.INCOMPLETE
            ep.problems.append('no END, ERROR or ABORTED event')
            n = max([0, *b.steps, *b.next_views])
        else:
            ep.end_time_ns = b.terminal_ns
            ep.message = term.message
            event = int(term.event)
            if event == END:
                ep.outcome = Outcome.SUCCESS if term.success else Outcome.FAILURE
                n = int(term.path_length)
            else:
                ep.outcome = Outcome.ERROR if event == ERROR else Outcome.ABORTED
                n = max([0, *b.steps])
            ep.path_length = n
        if self._events_only:
            for k in range(1, n + 1):
                step = b.steps.get(k)
                if step is None:
                    ep.problems.append(f'no STEP event for step {k}')
                    continue
                ep.actions.append(int(step.action_id))
                ep.rewards.append(float(step.reward))
                ep.identified.append(tuple(bool(x) for x in step.identified))
            return ep
        for k in range(n + 1):
            view = b.views.get(k, EpisodeView(k))
            view.detection = b.detections.get(k)
            if view.viewpoint is None:
                ep.problems.append(f'no view served for step {k}')
            elif self._images and view.image is None:
                ep.problems.append(f'no image for step {k} (stamp {view.stamp_ns})')
            if view.detection is None:
                ep.problems.append(f'no detection for step {k}')
            elif view.viewpoint is not None and int(view.detection.view_index) != view.view_index:
                ep.problems.append(
                    f'step {k}: detection is for view {view.detection.view_index}, the view '
                    f'served was {view.view_index}'
                )
            ep.views.append(view)
        first = ep.views[0] if ep.views and ep.views[0].viewpoint is not None else None
        if b.start is not None and first and int(b.start.view_index) != first.view_index:
            ep.problems.append(
                f'START names view {b.start.view_index}, view {first.view_index} was served'
            )
        for k in range(1, n + 1):
            nv = b.next_views.get(k)
            step = b.steps.get(k)
            if nv is None:
                ep.problems.append(f'no NextView for step {k}')
            else:
                ep.next_views.append(nv)
                before, after = ep.views[k - 1], ep.views[k]
                if before.viewpoint is not None and int(nv.current_index) != before.view_index:
                    ep.problems.append(
                        f'step {k}: NextView moves from view {nv.current_index}, the camera was '
                        f'at {before.view_index}'
                    )
                if after.viewpoint is not None and int(nv.requested_index) != after.view_index:
                    ep.problems.append(
                        f'step {k}: NextView asked for view {nv.requested_index}, '
                        f'{after.view_index} was served'
                    )
            if step is None:
                if term is None or int(term.event) == END or k < n:
                    ep.problems.append(f'no STEP event for step {k}')
                if nv is not None:
                    ep.actions.append(int(nv.action_id))
                continue
            if nv is not None and int(nv.action_id) != int(step.action_id):
                ep.problems.append(
                    f'step {k}: NextView action {nv.action_id}, STEP event action {step.action_id}'
                )
            ep.actions.append(int(step.action_id))
            ep.rewards.append(float(step.reward))
            ep.identified.append(tuple(bool(x) for x in step.identified))
        return ep


def episode_transitions(
    episode: Episode,
    observation_fn: Callable[[np.ndarray, Any, Episode], np.ndarray] = default_observation,
    *,
    failure_terminates: bool = True,
) -> list[Transition]:
    """The transitions of one trainable episode.

    :param episode: an episode with ``trainable`` true.
    :param observation_fn: ``(image, detection, episode) -> state``; called once per view.
    :param failure_terminates: whether the last transition of a failed episode is terminal
        (the paper's setting: its -1 ends the episode). ``False`` marks it ``truncated``
        instead (the step budget ran out), so that a learner bootstraps from its next state.
    :return: one transition per action, in step order.
    :raises ValueError: for an episode that is not trainable.
    """
    if not episode.trainable:
        why = '; '.join(episode.problems) or f'its outcome is {episode.outcome}'
        raise ValueError(f'episode {episode.episode_id} is not trainable: {why}')
    states = []
    for view in episode.views:
        if view.image is None:
            raise ValueError(f'episode {episode.episode_id} was read without images')
        states.append(observation_fn(view.image, view.detection, episode))
    out = []
    n = len(episode.actions)
    for k in range(n):
        last = k == n - 1
        terminal = last and (episode.success or failure_terminates)
        out.append(
            Transition(
                obs=states[k],
                action=episode.actions[k],
                reward=episode.rewards[k],
                next_obs=states[k + 1],
                terminated=terminal,
                truncated=last and not terminal,
                episode_id=episode.episode_id,
                step=k,
            )
        )
    return out


def bag_namespace(bag: BagReader) -> str:
    """The namespace a bag's episodes were recorded under, from its ``<ns>/episode`` topic.

    :param bag: an open bag.
    :return: the namespace (``/aod`` by default, ``/`` for the root); :data:`NAMESPACE` when
        the bag has no episode topic.
    :raises AmbiguousNamespaceError: when it holds episode topics of several namespaces.
    """
    suffix = '/episode'
    found = sorted(
        name[: -len(suffix)] or '/'
        for name, info in bag.topics.items()
        if name.endswith(suffix) and info.typename == EPISODE_EVENT
    )
    if len(found) > 1:
        raise AmbiguousNamespaceError(bag.path, found)
    return found[0] if found else NAMESPACE


def iter_episodes(
    bag: str | Path | BagReader,
    *,
    images: bool = True,
    events_only: bool = False,
    namespace: str | None = None,
    reorder_window_ns: int = DEFAULT_REORDER_WINDOW_NS,
) -> Iterator[Episode]:
    """Episodes of a bag, each yielded as soon as it is complete (memory: the open ones).

    :param bag: a bag path or an open :class:`BagReader`.
    :param images: decode and keep the images.
    :param events_only: read only ``/aod/episode`` (outcomes, paths lengths, actions).
    :param namespace: the graph namespace the bag was recorded in (``None``: the one its
        episode topic names, :func:`bag_namespace`).
    :param reorder_window_ns: see :class:`EpisodeAssembler`.
    :return: an iterator of :class:`Episode`, in completion order.
    :raises AmbiguousNamespaceError: with ``namespace=None``, for a bag of several namespaces.
    """
    reader = bag if isinstance(bag, BagReader) else BagReader(bag)
    try:
        assembler = EpisodeAssembler(
            namespace=bag_namespace(reader) if namespace is None else namespace,
            images=images,
            events_only=events_only,
            reorder_window_ns=reorder_window_ns,
        )
        present = set(reader.topics)
        topics = [t for t in assembler.topics if t in present]
        for message in reader.messages(topics):
            yield from assembler.add(message)
        yield from assembler.finish()
    finally:
        if reader is not bag:
            reader.close()


def iter_transitions(
    bag: str | Path | BagReader,
    observation_fn: Callable[[np.ndarray, Any, Episode], np.ndarray] = default_observation,
    *,
    failure_terminates: bool = True,
    policies: Iterable[str] | None = None,
    namespace: str | None = None,
) -> Iterator[Transition]:
    """Transitions of every trainable episode of a bag, streamed episode by episode.

    :param bag: a bag path or an open :class:`BagReader`.
    :param observation_fn: ``(image, detection, episode) -> state``.
    :param failure_terminates: see :func:`episode_transitions`.
    :param policies: only episodes of these behaviour policies; ``None`` for all.
    :param namespace: the graph namespace the bag was recorded in (``None``: read from the bag).
    :return: an iterator of :class:`Transition`.
    """
    keep = set(policies) if policies is not None else None
    for episode in iter_episodes(bag, namespace=namespace):
        if episode.trainable and (keep is None or episode.policy in keep):
            yield from episode_transitions(
                episode, observation_fn, failure_terminates=failure_terminates
            )


@dataclass
class PolicyStats:
    """SR and APL of one behaviour policy over the episodes of a bag."""

    policy: str
    outcomes: Counter[str] = field(default_factory=Counter)
    """Episodes per :class:`Outcome` value."""
    counted_episodes: list[tuple[bool, int]] = field(default_factory=list)
    """``(success, path length)`` of each counted episode."""

    @property
    def counted(self) -> int:
        """Episodes that ended with END (successes and failures)."""
        return self.outcomes[Outcome.SUCCESS] + self.outcomes[Outcome.FAILURE]

    @property
    def rates(self) -> Rates:
        """SR and APL over the counted episodes (``None`` where there are none)."""
        return rates(self.counted_episodes)

    @property
    def sr(self) -> float | None:
        """Success rate over counted episodes."""
        return self.rates.sr

    @property
    def apl(self) -> float | None:
        """Average path length of the successful episodes."""
        return self.rates.apl

    @property
    def apl_all(self) -> float | None:
        """Average path length over every counted episode (failures at their full length)."""
        return self.rates.apl_all

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        figures = self.rates
        return {
            'policy': self.policy,
            'episodes': sum(self.outcomes.values()),
            'counted': self.counted,
            'outcomes': {o.value: self.outcomes[o] for o in Outcome},
            'sr': figures.sr,
            'apl': figures.apl,
            'apl_all': figures.apl_all,
        }


def episode_stats(episodes: Iterable[Episode]) -> dict[str, PolicyStats]:
    """SR and APL per behaviour policy.

    :param episodes: e.g. ``iter_episodes(bag, events_only=True)``.
    :return: policy name -> stats, sorted by name.
    """
    stats: dict[str, PolicyStats] = {}
    for ep in episodes:
        s = stats.setdefault(ep.policy, PolicyStats(ep.policy))
        s.outcomes[ep.outcome.value] += 1
        if ep.counted:
            s.counted_episodes.append((ep.success, ep.path_length))
    return dict(sorted(stats.items()))
