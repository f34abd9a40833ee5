"""The viewpoint server: serves the requested view of a scene as an image and a viewpoint.

It answers ``/aod/view_request`` (an episode's start view, or a teleoperation request with an
empty episode id) and ``/aod/next_view`` (the view the policy moves to, ``requested_index``)
by publishing ``/aod/image`` (``rgb8``, the scene's image at full resolution) and
``/aod/viewpoint`` with the same header stamp, the request's episode id and step, the scene,
index, elevation, azimuth and source image id. Stamps are unique and increasing within the
process, so that an image is tied to exactly one viewpoint.

A request it cannot serve (unknown scene, index outside the grid, a malformed message) gets a
logged error and an ``EpisodeEvent`` ``ERROR`` naming the episode and the reason, with the
request's header stamp (what the policy ties it to); nothing is published on ``/aod/image``,
so nobody sees a stale image. Strings of a request are clipped in the log and the ERROR.

Requests are queued per policy session (the prefix of the episode id) and served once the
transport has handed over what was waiting (:meth:`ViewpointServer.flush`): one request of
each session in turn, oldest first, so that a flood of one session's requests (or of forged
ones) does not starve another's. At most ``max_queued`` requests wait; past that the oldest
of the longest queue is dropped, counted (:attr:`ViewpointServer.dropped`) and logged.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bilinear_aod.interfaces import messages
from bilinear_aod.nodes.base import NodeLogic, Ports
from bilinear_aod.nodes.guard import InputGuard, InputLimits, clip, session_of
from bilinear_aod.nodes.sources import open_source
from bilinear_aod.paths import default_data_dir
from bilinear_aod.scenes.source import SceneSource, UnknownViewError

__all__ = ['ViewpointServer', 'ViewpointServerParams']


@dataclass(frozen=True)
class ViewpointServerParams(InputLimits):
    """Parameters of the viewpoint server (with the bounds of :class:`InputLimits`)."""

    source: str = 'bop'
    """Scene source: ``bop`` (a BOP / T-LESS dataset folder, parameter ``data``) or ``bag`` (a
    scene bag, parameter ``scene_bag``)."""
    data: str = ''
    """Dataset root for ``source=bop``; empty: the project's default data folder
    (``$BILINEAR_AOD_DATA`` or ``data/synth``)."""
    scene_bag: str = ''
    """Scene bag folder for ``source=bag`` (every view as ``/aod/image`` + ``/aod/viewpoint``)."""
    frame_id: str = 'camera'
    """``header.frame_id`` of the images and viewpoints."""
    max_queued: int = 10000
    """Requests kept waiting to be served; past that the oldest of the longest session queue
    is dropped (counted and logged)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_queued < 1:
            raise ValueError(f'max_queued must be >= 1, got {self.max_queued}')
        if self.source not in ('bop', 'bag'):
            raise ValueError(f"source must be 'bop' or 'bag', got {self.source!r}")
        if self.source == 'bag' and not self.scene_bag:
            raise ValueError("source 'bag' needs scene_bag (a scene bag folder)")


class ViewpointServer(NodeLogic):
    """Serves views of a scene source on request.

    :param params: its parameters.
    :param ports: its ports.
    :param source: a scene source to serve instead of the one the parameters name (tests,
        tools).
    """

    NAME = 'viewpoint_server'
    PARAMS = ViewpointServerParams
    PUBLISHES = ('image', 'viewpoint', 'episode')
    SUBSCRIPTION_DEPTH = 1000  # a burst waits in the reader, not overwritten, until flush
    tick_period_s = 1.0

    def __init__(
        self, params: ViewpointServerParams, ports: Ports, source: SceneSource | None = None
    ) -> None:
        super().__init__(params, ports)
        self.source = source or open_source(
            params.source, params.data or default_data_dir(), params.scene_bag
        )
        self.served = 0
        """Views served so far."""
        self.rejected = 0
        """Requests answered with an error."""
        self.dropped = 0
        """Requests dropped unserved because more than ``max_queued`` were waiting."""
        self._queues: dict[str, deque[tuple[Any, str, str]]] = {}
        self._queued = 0
        self._last_stamp = 0
        self.log.info(
            f'serving {len(self.source.scene_ids())} scenes: {", ".join(self.source.scene_ids())}'
        )

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """``view_request`` and ``next_view``."""
        return {'view_request': self.on_view_request, 'next_view': self.on_next_view}

    def _stamp(self) -> int:
        # Unique and increasing, even when the wall clock stalls or steps back.
        self._last_stamp = max(self.ports.now_ns(), self._last_stamp + 1)
        return self._last_stamp

    @property
    def checks(self) -> InputGuard:
        """The checks of incoming requests and their counts."""
        assert self.guard is not None  # ViewpointServerParams are InputLimits
        return self.guard

    def on_view_request(self, msg: Any) -> None:
        """Queue a ``ViewRequest``."""
        self._queue(msg, 'index', 'view_request')

    def on_next_view(self, msg: Any) -> None:
        """Queue the view a ``NextView`` asks for."""
        self._queue(msg, 'requested_index', 'next_view')

    @property
    def queued(self) -> int:
        """Requests waiting to be served."""
        return self._queued

    def _queue(self, msg: Any, index_field: str, topic: str) -> None:
        session = session_of(str(getattr(msg, 'episode_id', '')))
        self._queues.setdefault(session, deque()).append((msg, index_field, topic))
        self._queued += 1
        if self._queued > self.params.max_queued:
            longest = max(self._queues, key=lambda k: len(self._queues[k]))
            old, _, old_topic = self._queues[longest].popleft()
            self._queued -= 1
            self.dropped += 1
            self.checks.reject(
                'request dropped unserved',
                f'a request on {old_topic} of session {clip(longest, 40)} (episode '
                f'{clip(getattr(old, "episode_id", ""), 40)}): more than '
                f'{self.params.max_queued} waiting',
            )

    def flush(self) -> None:
        """Serve what is queued: one request of each session in turn, oldest first."""
        while self._queued:
            for session in list(self._queues):
                waiting = self._queues[session]
                msg, index_field, topic = waiting.popleft()
                self._queued -= 1
                if not waiting:
                    del self._queues[session]
                self._serve(msg, index_field, topic)

    def tick(self) -> None:
        """Log the rejections held back by the rate limit."""
        self.checks.log.flush()

    def close(self) -> None:
        """Log what was held back by the rate limit, and the counts."""
        self.checks.log.flush(everything=True)
        self.log.info(
            f'served {self.served} views, answered {self.rejected} with an error, dropped '
            f'{self.dropped} unserved; '
            f'rejected: {dict(sorted(self.checks.rejected.items()))}'
        )

    def _serve(self, msg: Any, index_field: str, topic: str) -> None:
        episode_id = str(getattr(msg, 'episode_id', ''))
        scene_id = str(getattr(msg, 'scene_id', ''))
        try:
            step = int(msg.step)
            index = int(getattr(msg, index_field))
            view = self.source.view(scene_id, index)
        except UnknownViewError as exc:
            self._reject(episode_id, scene_id, msg, f'{topic}: {clip(exc, 200, quote=False)}')
            return
        except (AttributeError, TypeError, ValueError) as exc:
            reason = f'{topic}: malformed request: {clip(exc, 200, quote=False)}'
            self._reject(episode_id, scene_id, msg, reason)
            return
        stamp = self._stamp()
        frame = self.params.frame_id
        self.publish('image', messages.image(view.image, stamp, frame))
        self.publish(
            'viewpoint',
            messages.viewpoint(
                stamp,
                episode_id=episode_id,
                step=step,
                scene_id=scene_id,
                index=index,
                elevation_deg=view.elevation_deg,
                azimuth_deg=view.azimuth_deg,
                image_id=view.image_id,
                frame_id=frame,
            ),
        )
        self.served += 1

    def _reject(self, episode_id: str, scene_id: str, msg: Any, reason: str) -> None:
        self.rejected += 1
        who = f'episode {clip(episode_id, 40)}' if episode_id else 'a teleoperation request'
        self.checks.log.error('request it cannot serve', f'cannot serve {who}: {reason}')
        step = getattr(msg, 'step', 0)
        index = getattr(msg, 'requested_index', getattr(msg, 'index', 0))
        try:
            step, index = int(step), int(index)
        except (TypeError, ValueError):
            step, index = 0, 0
        try:  # the ERROR answers this request: the policy ties it by the request's stamp
            stamp = messages.stamp_ns(msg)
        except (AttributeError, TypeError, ValueError):
            stamp = self._stamp()
        self.publish(
            'episode',
            messages.episode_event(
                stamp,
                messages.ERROR,
                episode_id=episode_id,
                scene_id=scene_id,
                step=max(step, 0) & 0xFFFFFFFF,
                view_index=index,
                message=f'viewpoint_server: {reason}',
            ),
        )
