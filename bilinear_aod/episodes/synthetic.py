"""Synthetic episode bags: the graph's protocol with fake images, for tests and demos.

:func:`synthetic_episode` plays one episode of the protocol (START, served views, detections,
NextView, STEP, END / ERROR / ABORTED) on the 7 x 18 grid with a seeded random policy and
returns its messages with log times; :func:`write_synthetic_bag` interleaves several episodes,
jitters their receive times (so messages of a step arrive out of order, as a recorder logging
at receive time sees them) and writes a bag. Each fake image encodes its view so that a test
can tell which view it is: pixel (0, 0) is ``(view_index, step, episode number)`` mod 256.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
import random
from typing import Any

import numpy as np

from bilinear_aod.episodes.writer import BagWriter
from bilinear_aod.interfaces import NAMESPACE, messages
from bilinear_aod.outcome import OUTCOMES, EpisodeOutcome, Outcome
from bilinear_aod.scenes.grid import AZIMUTH_STEP_DEG, DIRECTIONS, ELEVATIONS_DEG, GRID

__all__ = ['SyntheticEpisode', 'synthetic_episode', 'write_synthetic_bag']


@dataclass
class SyntheticEpisode:
    """The truth about one synthetic episode, to compare a rebuilt one with."""

    number: int
    """Its number (its id is ``ep<number>``; its images encode it)."""
    policy: str
    """The behaviour policy name its events carry."""
    result: EpisodeOutcome
    """How it went: scene, targets, start view, outcome, path, actions, id and the terminal
    message, as :attr:`bilinear_aod.episodes.Episode.result` rebuilds it from the bag."""
    rewards: list[float] = field(default_factory=list)
    """``rewards[k]`` was received for the k-th action."""
    messages: list[tuple[str, Any, int]] = field(default_factory=list)
    """(topic, message, log time) in publication order."""


def fake_image(view_index: int, step: int, number: int, size: tuple[int, int]) -> np.ndarray:
    """A recognisable H x W x 3 uint8 image: a gradient, pixel (0, 0) encodes the view."""
    h, w = size
    image = np.empty((h, w, 3), np.uint8)
    image[:] = ((np.arange(w, dtype=np.uint32) * 7 + view_index * 13) % 256).astype(np.uint8)[
        None, :, None
    ]
    image[0, 0] = (view_index % 256, step % 256, number % 256)
    return image


def synthetic_episode(
    number: int,
    t0_ns: int,
    *,
    rng: random.Random,
    outcome: str = 'success',
    steps: int = 4,
    image_size: tuple[int, int] = (48, 64),
    policy: str = 'random',
    scene_id: str = '000001',
    target_ids: Sequence[int] = (5,),
    dt_ns: int = 1_000_000,
    namespace: str = NAMESPACE,
) -> SyntheticEpisode:
    """One episode of the protocol.

    :param number: episode number (its id is ``ep<number>``).
    :param t0_ns: log time of its START.
    :param rng: the random policy's generator.
    :param outcome: ``success`` / ``failure`` (END after ``steps`` actions), ``error`` /
        ``aborted`` (the terminal event after ``steps // 2`` actions).
    :param steps: actions taken.
    :param image_size: (H, W) of the fake images.
    :param policy: behaviour policy name.
    :param scene_id: scene.
    :param target_ids: targets.
    :param dt_ns: log time between consecutive messages.
    :param namespace: the graph namespace of its topics.
    :return: the episode's truth and messages.
    :raises ValueError: for an outcome outside :data:`~bilinear_aod.outcome.OUTCOMES`.
    """
    ns = namespace.rstrip('/')
    episode_id, ended = f'ep{number}', Outcome(outcome)
    if ended not in OUTCOMES:
        raise ValueError(f'a synthetic episode ends with {", ".join(OUTCOMES)}, not {outcome!r}')
    t = t0_ns
    targets = list(target_ids)
    sent: list[tuple[str, Any, int]] = []
    views: list[int] = []
    actions: list[int] = []
    rewards: list[float] = []

    def emit(topic: str, msg: Any) -> None:
        nonlocal t
        sent.append((topic, msg, t))
        t += dt_ns

    def event(kind: int, step: int, view: int, **kw: Any) -> Any:
        return messages.episode_event(
            t,
            kind,
            episode_id=episode_id,
            scene_id=scene_id,
            target_ids=targets,
            step=step,
            view_index=view,
            policy=policy,
            **kw,
        )

    def serve(step: int, view: int, final_hit: bool) -> None:
        stamp = t
        row, col = GRID.cell(view)
        emit(f'{ns}/image', messages.image(fake_image(view, step, number, image_size), stamp))
        emit(
            f'{ns}/viewpoint',
            messages.viewpoint(
                stamp,
                episode_id=episode_id,
                step=step,
                scene_id=scene_id,
                index=view,
                elevation_deg=ELEVATIONS_DEG[row],
                azimuth_deg=AZIMUTH_STEP_DEG * col,
                image_id=row * 72 + col * 4,  # every fourth of T-LESS's 72 azimuths
            ),
        )
        score = 0.95 if final_hit else 0.3
        emit(
            f'{ns}/detection',
            messages.detection(
                stamp,
                episode_id=episode_id,
                step=step,
                scene_id=scene_id,
                view_index=view,
                object_ids=targets,
                scores=np.full(len(targets), score, np.float32),
                identified=np.full(len(targets), final_hit, bool),
                boxes=[(10.0, 12.0, 5.0, 6.0, 0.0)] * len(targets),
                threshold=0.9,
            ),
        )

    view = rng.randrange(GRID.n_views)
    views.append(view)
    emit(f'{ns}/episode', event(messages.START, 0, view))
    counted = ended in (Outcome.SUCCESS, Outcome.FAILURE)
    n = steps if counted else steps // 2
    serve(0, view, ended == Outcome.SUCCESS and n == 0)
    for k in range(1, n + 1):
        direction = rng.randrange(4)
        nxt = GRID.move(view, DIRECTIONS[direction])
        emit(
            f'{ns}/next_view',
            messages.next_view(
                t,
                episode_id=episode_id,
                step=k,
                scene_id=scene_id,
                current_index=view,
                action_id=direction,
                direction=direction,
                step_size=1,
                requested_index=nxt,
                q_values=np.array([rng.random() for _ in range(4)], np.float32),
            ),
        )
        last = k == n and counted
        hit = last and ended == Outcome.SUCCESS
        serve(k, nxt, hit)
        reward = (1.0 if hit else -1.0) if last else 0.0
        emit(
            f'{ns}/episode',
            event(
                messages.STEP,
                k,
                nxt,
                action_id=direction,
                reward=reward,
                identified=np.full(len(targets), hit, bool),
            ),
        )
        actions.append(direction)
        rewards.append(reward)
        views.append(nxt)
        view = nxt
    message = ''
    if counted:
        emit(
            f'{ns}/episode',
            event(messages.END, n, view, success=ended == Outcome.SUCCESS, path_length=n),
        )
    else:
        kind = messages.ERROR if ended == Outcome.ERROR else messages.ABORTED
        message = f'synthetic {ended}'
        emit(f'{ns}/episode', event(kind, n, view, message=message))
    result = EpisodeOutcome(
        scene_id,
        views[0],
        tuple(target_ids),
        ended,
        n,
        tuple(views),
        tuple(actions),
        episode_id=episode_id,
        message=message,
    )
    return SyntheticEpisode(number, policy, result, rewards, sent)


def write_synthetic_bag(
    path: str | Path,
    outcomes: Sequence[str],
    *,
    seed: int = 0,
    steps: int | Sequence[int] = 4,
    interleave: int = 2,
    jitter_ns: int = 0,
    image_size: tuple[int, int] = (48, 64),
    policies: Sequence[str] = ('random',),
    t0_ns: int = 1_700_000_000_000_000_000,
    namespace: str = NAMESPACE,
    **writer_options: Any,
) -> list[SyntheticEpisode]:
    """Write a bag of synthetic episodes.

    :param path: the new bag folder.
    :param outcomes: one outcome per episode (``success``, ``failure``, ``error``,
        ``aborted``).
    :param seed: seeds the policy and the jitter.
    :param steps: actions per episode (one value, or one per episode).
    :param interleave: episodes running at the same time (their messages interleave).
    :param jitter_ns: each message's receive time is its send time plus up to this much, so
        messages within that window are logged out of order.
    :param image_size: (H, W) of the fake images.
    :param policies: behaviour policy names, used in turn.
    :param t0_ns: log time of the first START.
    :param namespace: the graph namespace of the topics.
    :param writer_options: passed to :class:`BagWriter`.
    :return: the episodes written, in start order.
    """
    rng = random.Random(seed)
    per = [steps] * len(outcomes) if isinstance(steps, int) else list(steps)
    episodes = []
    dt = 1_000_000
    for i, outcome in enumerate(outcomes):
        lane, slot = i % interleave, i // interleave
        # Episodes in one lane follow each other; lanes run side by side, offset by dt / 2.
        start = t0_ns + slot * (per[i] + 2) * 8 * dt + lane * (dt // max(interleave, 1))
        episodes.append(
            synthetic_episode(
                i,
                start,
                rng=rng,
                outcome=outcome,
                steps=per[i],
                image_size=image_size,
                policy=policies[i % len(policies)],
                dt_ns=dt,
                namespace=namespace,
            )
        )
    records = [
        (log_time + (rng.randrange(jitter_ns) if jitter_ns else 0), topic, msg)
        for ep in episodes
        for topic, msg, log_time in ep.messages
    ]
    records.sort(key=lambda r: r[0])
    with BagWriter(path, **writer_options) as bag:
        for log_time, topic, msg in records:
            bag.write(topic, msg, log_time)
    return episodes
