"""The viewpoint server: serves the requested view of a scene as an image and a viewpoint.

It answers ``/aod/view_request`` (an episode's start view, or a teleoperation request with an
empty episode id) and ``/aod/next_view`` (the view the policy moves to, ``requested_index``)
by publishing ``/aod/image`` (``rgb8``, the scene's image at full resolution) and
``/aod/viewpoint`` with the same header stamp, the request's episode id and step, the scene,
index, elevation, azimuth and source image id. Stamps are unique and increasing within the
process, so that an image is tied to exactly one viewpoint.

A request it cannot serve (unknown scene, index outside the grid, a malformed message) gets a
logged error and an ``EpisodeEvent`` ``ERROR`` naming the episode and the reason; nothing is
published on ``/aod/image``, so nobody sees a stale image.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bilinear_aod.interfaces import messages
from bilinear_aod.nodes.base import NodeLogic, Ports
from bilinear_aod.nodes.sources import open_source
from bilinear_aod.paths import default_data_dir
from bilinear_aod.scenes.source import SceneSource, UnknownViewError

__all__ = ['ViewpointServer', 'ViewpointServerParams']


@dataclass(frozen=True)
class ViewpointServerParams:
    """Parameters of the viewpoint server."""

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

    def __post_init__(self) -> None:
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

    def on_view_request(self, msg: Any) -> None:
        """Serve a ``ViewRequest``."""
        self._serve(msg, 'index', 'view_request')

    def on_next_view(self, msg: Any) -> None:
        """Serve the view a ``NextView`` asks for."""
        self._serve(msg, 'requested_index', 'next_view')

    def _serve(self, msg: Any, index_field: str, topic: str) -> None:
        episode_id = str(getattr(msg, 'episode_id', ''))
        scene_id = str(getattr(msg, 'scene_id', ''))
        try:
            step = int(msg.step)
            index = int(getattr(msg, index_field))
            view = self.source.view(scene_id, index)
        except UnknownViewError as exc:
            self._reject(episode_id, scene_id, msg, f'{topic}: {exc}')
            return
        except (AttributeError, TypeError, ValueError) as exc:
            self._reject(episode_id, scene_id, msg, f'{topic}: malformed request: {exc}')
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
        who = f'episode {episode_id!r}' if episode_id else 'a teleoperation request'
        self.log.error(f'cannot serve {who}: {reason}')
        step = getattr(msg, 'step', 0)
        index = getattr(msg, 'requested_index', getattr(msg, 'index', 0))
        try:
            step, index = int(step), int(index)
        except (TypeError, ValueError):
            step, index = 0, 0
        self.publish(
            'episode',
            messages.episode_event(
                self._stamp(),
                messages.ERROR,
                episode_id=episode_id,
                scene_id=scene_id,
                step=max(step, 0) & 0xFFFFFFFF,
                view_index=index,
                message=f'viewpoint_server: {reason}',
            ),
        )
