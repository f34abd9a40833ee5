"""Offline DQN: train a Q-network from recorded episode bags only, with no environment.

The transitions (s, a, r, s', done) are rebuilt from each bag's ``/aod/image``,
``/aod/next_view``, ``/aod/episode`` and ``/aod/detection`` by
:func:`bilinear_aod.episodes.iter_transitions`, with observations made by the same
:func:`~bilinear_aod.envs.observation.make_observation` the env and the policy node use.
They fill the replay buffer once; then the agent runs ``updates`` gradient updates on it,
syncing the target network every ``target_sync_updates``. The run folder has the same
checkpoint format as online training (``checkpoint.pt`` + ``config.json``), so ``evaluate``,
the nodes and ``--resume``-free reloading treat both alike.

Model selection from the bags alone (``OfflineConfig.holdout``): a seeded fraction of the
recorded episodes (or of the scenes) is held out of the replay buffer, and every
``eval_every`` updates the greedy policy is rolled out from each held-out episode's start view
on the *recorded views*: the task's dynamics are known (the action -> next view table of
:func:`bilinear_aod.task.next_views`), and the image and detection at every (scene, view) any
episode of the bags visited are in the bags (:class:`RecordedViews`, served as an env by
:class:`RecordedEnv` to the one episode loop, :func:`bilinear_aod.evaluate.evaluate`). A
rollout succeeds where a recorded detection identifies the target(s), fails at the action
limit, and goes *off the data* where it reaches a view no episode recorded for that scene.
The pessimistic SR (off-data counted as failure; :data:`BAG_SR`) is what ``best/`` is selected
on; the optimistic SR (off-data counted as success) and the coverage bound the live SR of the
same starts from above and say how much of the score the data could check.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import csv
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
import time
from typing import Any, NamedTuple

import numpy as np
from tqdm.auto import tqdm

from bilinear_aod.agents.checkpoint import CHECKPOINT_FILE, save_checkpoint
from bilinear_aod.agents.dqn import DQNAgent, DQNConfig
from bilinear_aod.compute import resolve_compute
from bilinear_aod.envs.baselines import Policy, QPolicy
from bilinear_aod.envs.observation import make_observation, message_observation, observation_shape
from bilinear_aod.episodes import Episode, episode_transitions, iter_episodes
from bilinear_aod.errors import BilinearAodError
from bilinear_aod.evaluate import EpisodePlan, EvalResult, evaluate, start_seed
from bilinear_aod.experiments import task_variant
from bilinear_aod.interfaces.messages import identified_ids, identified_mask
from bilinear_aod.nets import QNetConfig
from bilinear_aod.scenes.grid import GRID
from bilinear_aod.task import TaskConfig, next_views
from bilinear_aod.train import BEST_DIR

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

BAG_SR = 'select/bag_sr'
"""The bag selection's metric: pessimistic SR of the held-out starts on the recorded views."""

HOLDOUT_UNITS: tuple[str, ...] = ('episode', 'scene')
"""What the held-out fraction is drawn over: recorded episodes, or whole scenes."""

OFFLINE_CSV = 'offline.csv'
"""Per-logging-period metrics of an offline run."""


class OfflineDataError(BilinearAodError):
    """The bags hold no usable transitions for the task."""


class HoldoutError(OfflineDataError):
    """The bags cannot be split into training and held-out episodes as asked."""


class InconsistentBagsError(OfflineDataError):
    """The bags disagree with each other, or with the task, about a scene's views."""


@dataclass(frozen=True)
class OfflineConfig:
    """Settings of an offline run (the DQN's own settings are in :class:`DQNConfig`)."""

    updates: int = 20_000
    """Gradient updates on the fixed dataset."""
    target_sync_updates: int = 500
    """Copy the online network into the target network every this many updates."""
    log_every: int = 100
    """Write a row of metrics every this many updates."""
    image_size: int = 64
    """Observation side the images are resized to (paper: 64)."""
    policies: tuple[str, ...] | None = None
    """Only episodes of these behaviour policies; ``None``: every trainable episode."""
    progress: bool = True
    """Show a progress bar."""
    keep_best: str | Mapping[str, str] | None = None
    """A metric of the evaluation (e.g. ``sr_seen`` from the callback, or :data:`BAG_SR`):
    whenever it beats its best value so far, the agent is also saved to
    ``<run folder>/best/`` (a run folder of its own, with the update count and value in its
    config's ``extra.best``), as online training does. A mapping ``{folder: metric}`` keeps one
    copy per metric (e.g. ``{'best': BAG_SR, 'best_live': 'select/sr_seen'}``). ``None``: no
    best copy. Select on the seen (training) scenes or the held-out episodes, never on the
    unseen scenes a result is reported on."""
    holdout: float = 0.0
    """Fraction of the trainable episodes held out of the replay buffer for the bag selection
    (e.g. 0.2); 0: none held out, no bag selection."""
    holdout_by: str = 'episode'
    """``episode``: hold out that fraction of each behaviour policy's episodes; ``scene``:
    hold out every episode of that fraction of the scenes (a score on scenes the network never
    trained on, at the cost of their transitions)."""
    holdout_seed: int = 0
    """Seeds the draw of the held-out episodes or scenes."""
    namespace: str | None = None
    """Graph namespace the bags were recorded in (``None``: the one each bag holds)."""

    def __post_init__(self) -> None:
        for name in ('updates', 'target_sync_updates', 'log_every', 'image_size'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} must be at least 1, got {getattr(self, name)}')
        if self.holdout and not 0.0 < self.holdout < 1.0:
            raise ValueError(
                f'holdout must be a fraction strictly between 0 and 1 (or 0 for none), '
                f'got {self.holdout}'
            )
        if self.holdout_by not in HOLDOUT_UNITS:
            raise ValueError(f'holdout_by must be one of {HOLDOUT_UNITS}, got {self.holdout_by!r}')

    @property
    def best_copies(self) -> dict[str, str]:
        """``{folder: metric}`` of the best copies kept (``keep_best`` spelled out)."""
        if self.keep_best is None:
            return {}
        if isinstance(self.keep_best, str):
            return {BEST_DIR: self.keep_best}
        return dict(self.keep_best)


@dataclass
class OfflineResult:
    """What :func:`train_offline` returns."""

    run_dir: Path
    agent: DQNAgent
    transitions: int
    """Transitions loaded."""
    episodes_by_policy: dict[str, int]
    """Trainable episodes loaded per behaviour policy."""
    history: list[dict[str, float]]
    best: dict[str, float] | None = None
    """The update count and metric value of the copy in ``best/`` (``keep_best``)."""
    bests: dict[str, dict[str, float]] = field(default_factory=dict)
    """Every best copy kept: folder -> its update count and metric value."""
    holdout: dict[str, Any] | None = None
    """The held-out split (:meth:`BagSelection.describe`), where ``holdout`` is set."""


def bag_observation_fn(
    variant: str, image_size: int, n_box_channels: int = 0
) -> Callable[[np.ndarray, Any, Any], np.ndarray]:
    """The observation function for rebuilt episodes, matching the env's observations.

    :param variant: ``map``, ``mop1`` or ``mop2``.
    :param image_size: observation side.
    :param n_box_channels: MOP2's box channels (the env's ``n_targets``).
    :return: ``(image, detection, episode) -> obs``.
    """

    n_box = n_box_channels if variant == 'mop2' else 0

    def fn(image: np.ndarray, detection: Any, episode: Any) -> np.ndarray:
        if not n_box:
            return make_observation(image, image_size)
        # The targets found so far: every view of the episode up to this one.
        k = next(i for i, v in enumerate(episode.views) if v.detection is detection)
        found = 0
        for view in episode.views[: k + 1]:
            if view.detection is not None:
                found |= identified_mask(view.detection, episode.target_ids)
        return message_observation(image, image_size, detection, episode.target_ids, found, n_box)

    return fn


class EpisodeKey(NamedTuple):
    """One trainable episode of the bags, as the held-out split sees it."""

    bag: str
    """The bag it was read from."""
    episode_id: str
    scene_id: str
    policy: str
    """The behaviour policy that played it."""


def holdout_split(
    episodes: Sequence[EpisodeKey], fraction: float, seed: int = 0, by: str = 'episode'
) -> frozenset[EpisodeKey]:
    """The held-out episodes: a seeded draw, independent of the order the bags were read in.

    :param episodes: every trainable episode.
    :param fraction: share held out, strictly between 0 and 1.
    :param seed: seeds the draw.
    :param by: ``episode``: ``round(fraction * n)`` of each behaviour policy's ``n``
        episodes; ``scene``: every episode of ``round(fraction * n)`` of the ``n`` scenes.
    :return: the held-out keys.
    :raises ValueError: for a fraction outside (0, 1) or an unknown ``by``.
    :raises HoldoutError: when the draw would hold out nothing or everything.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f'the held-out fraction must be strictly between 0 and 1, got {fraction}')
    if by not in HOLDOUT_UNITS:
        raise ValueError(f'holdout by must be one of {HOLDOUT_UNITS}, got {by!r}')
    rng = np.random.default_rng(seed)
    ordered = sorted(set(episodes))
    held: set[EpisodeKey] = set()
    if by == 'scene':
        scenes = sorted({e.scene_id for e in ordered})
        k = round(fraction * len(scenes))
        chosen = {scenes[i] for i in rng.permutation(len(scenes))[:k]}
        held = {e for e in ordered if e.scene_id in chosen}
        unit, n_units = 'scenes', len(scenes)
    else:
        for policy in sorted({e.policy for e in ordered}):
            mine = [e for e in ordered if e.policy == policy]
            k = round(fraction * len(mine))
            held.update(mine[i] for i in rng.permutation(len(mine))[:k])
        k, unit, n_units = len(held), 'episodes', len(ordered)
    if not held or len(held) == len(ordered):
        what = 'nothing' if not held else 'everything'
        raise HoldoutError(
            f'holding out {fraction:g} of {n_units} {unit} holds out {what}: choose a fraction '
            f'that leaves both a held-out and a training part, or record more episodes'
        )
    return frozenset(held)


@dataclass
class _RecordedView:
    identified: frozenset[int]
    """Object ids the recorded detection identifies."""
    obs: np.ndarray
    """The image-only observation."""
    image: np.ndarray | None = None
    """MOP2: the full image (its box channels are drawn in source pixels)."""
    detection: Any = None
    """MOP2: the detection (its boxes)."""
    source: str = ''
    """The bag and episode it was first recorded in."""


class RecordedViews:
    """Every (scene, view) the episodes of the bags visited: the partial model of the task.

    :param variant: ``map``, ``mop1`` or ``mop2``.
    :param image_size: observation side.
    :param n_box_channels: MOP2's box channels.
    """

    def __init__(self, variant: str, image_size: int, n_box_channels: int = 0) -> None:
        self.config = TaskConfig(variant=variant)
        self.image_size = image_size
        self.n_box_channels = n_box_channels if variant == 'mop2' else 0
        self._next = next_views(GRID, self.config)
        self._views: dict[tuple[str, int], _RecordedView] = {}

    def add(self, episode: Episode, bag: str | Path = '') -> None:
        """Record the views of one trainable episode read with its images.

        :param episode: the episode.
        :param bag: where it comes from (for error messages).
        :raises InconsistentBagsError: where a move of the episode is not the task's move, or
            a view's detection differs from the one recorded before for that (scene, view).
        """
        where = f'{bag}: episode {episode.episode_id} (scene {episode.scene_id})'
        path = episode.view_indices
        for k, action in enumerate(episode.actions):
            if not 0 <= action < self.config.n_actions or not 0 <= path[k] < GRID.n_views:
                raise InconsistentBagsError(
                    f'{where}: step {k + 1} has action {action} from view {path[k]}, outside '
                    f'the {self.config.variant} task; record the bags with that variant'
                )
            if self._next[path[k], action] != path[k + 1]:
                raise InconsistentBagsError(
                    f'{where}: action {action} at view {path[k]} led to view {path[k + 1]}, '
                    f'the task moves to {self._next[path[k], action]}; the bag was recorded '
                    'with another grid or action table than this task'
                )
        for view in episode.views:
            if view.image is None or view.detection is None:
                raise ValueError(f'{where} was read without images or detections')
            ids = identified_ids(view.detection)
            key = (episode.scene_id, view.view_index)
            known = self._views.get(key)
            if known is not None:
                if known.identified != ids:
                    raise InconsistentBagsError(
                        f'{where}: view {view.view_index} identifies objects {sorted(ids)}, '
                        f'{known.source} recorded {sorted(known.identified)} there; the bags '
                        'come from different datasets or detector settings: train on bags of '
                        'one dataset'
                    )
                continue
            mop2 = bool(self.n_box_channels)
            self._views[key] = _RecordedView(
                ids,
                make_observation(view.image, self.image_size),
                view.image if mop2 else None,
                view.detection if mop2 else None,
                f'{bag}: episode {episode.episode_id}',
            )

    def __len__(self) -> int:
        return len(self._views)

    def move(self, view: int, action: int) -> int:
        """The view an action leads to (the task's action table)."""
        return int(self._next[view, action])

    def has(self, scene_id: str, view: int) -> bool:
        """Whether some episode recorded this view of this scene."""
        return (scene_id, int(view)) in self._views

    def scene_ids(self) -> list[str]:
        """Scenes with recorded views, sorted."""
        return sorted({sid for sid, _ in self._views})

    def coverage(self) -> dict[str, int]:
        """Recorded views per scene (of ``GRID.n_views``)."""
        counts: dict[str, int] = {}
        for sid, _ in self._views:
            counts[sid] = counts.get(sid, 0) + 1
        return dict(sorted(counts.items()))

    def found_at(self, scene_id: str, view: int, targets: Sequence[int]) -> int:
        """Bit mask of the targets the recorded detection at a view identifies."""
        ids = self._views[(scene_id, int(view))].identified
        return sum(1 << i for i, t in enumerate(targets) if int(t) in ids)

    def observation(
        self, scene_id: str, view: int, targets: Sequence[int] = (), found: int = 0
    ) -> np.ndarray:
        """The observation at a recorded view, as the env makes it (a fresh array)."""
        rec = self._views[(scene_id, int(view))]
        if not self.n_box_channels:
            return rec.obs.copy()
        assert rec.image is not None
        return message_observation(
            rec.image, self.image_size, rec.detection, targets, found, self.n_box_channels
        )


class RecordedEnv:
    """The AOD task played on recorded views only, with the env's ``reset``/``step`` contract.

    Moves follow the task's action table; a move to a view no episode recorded for the scene
    ends the episode as a failure with ``info['off_data']`` true (its observation is zeros,
    never acted on). Rewards and the action limit are the task's (:class:`TaskConfig`).

    :param views: the recorded views.
    """

    def __init__(self, views: RecordedViews) -> None:
        self.views = views
        self.config = views.config
        self.scene_ids = views.scene_ids()
        self._scene = ''
        self._targets: tuple[int, ...] = ()
        self._view = 0
        self._found = 0
        self._steps = 0
        self._full = 0

    def _info(self, off_data: bool = False) -> dict[str, Any]:
        return {
            'scene_id': self._scene,
            'view_index': self._view,
            'targets': list(self._targets),
            'identified': [bool(self._found >> i & 1) for i in range(len(self._targets))],
            'step': self._steps,
            'off_data': off_data,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at a recorded view.

        :param seed: unused (the episode is given).
        :param options: ``scene_id``, ``start_view`` and ``targets``, all required.
        :return: observation and info.
        :raises ValueError: for a start view that was not recorded, or where the targets are
            already identified.
        """
        del seed
        opts = options or {}
        sid, start, targets = str(opts['scene_id']), int(opts['start_view']), opts['targets']
        if not self.views.has(sid, start):
            raise ValueError(f'scene {sid}: view {start} was not recorded; start elsewhere')
        self._scene, self._view, self._steps = sid, start, 0
        self._targets = tuple(int(t) for t in targets)
        self._full = (1 << len(self._targets)) - 1
        self._found = self.views.found_at(sid, start, self._targets)
        if self._found == self._full:
            raise ValueError(f'scene {sid}: the targets are already identified at view {start}')
        return self._observation(), self._info()

    def _observation(self) -> np.ndarray:
        return self.views.observation(self._scene, self._view, self._targets, self._found)

    def step(
        self, action: int | np.integer
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the camera on the recorded views.

        :param action: action id.
        :return: observation, reward, terminated (success), truncated (action limit, or off
            the data), info.
        """
        cfg = self.config
        a = int(action)
        if not 0 <= a < cfg.n_actions:
            raise ValueError(f'action {action!r} is outside 0..{cfg.n_actions - 1}')
        self._view = self.views.move(self._view, a)
        self._steps += 1
        if not self.views.has(self._scene, self._view):
            info = self._info(off_data=True)
            info['success'] = False
            obs = np.zeros(observation_shape(self.views.image_size, self.views.n_box_channels))
            return obs.astype(np.uint8), cfg.reward_failure, False, True, info
        self._found |= self.views.found_at(self._scene, self._view, self._targets)
        success = self._found == self._full
        truncated = not success and self._steps >= cfg.max_actions
        reward = (
            cfg.reward_success if success else cfg.reward_failure if truncated else cfg.reward_step
        )
        info = self._info()
        if success or truncated:
            info['success'] = success
        return self._observation(), float(reward), success, truncated, info


@dataclass
class BagSelection:
    """Scores a policy from the held-out episodes' start views on the recorded views."""

    env: RecordedEnv
    plans: list[EpisodePlan]
    """One episode per distinct held-out (scene, targets, start view)."""
    held_out: frozenset[EpisodeKey]
    """The held-out episodes."""
    by: str = 'episode'
    """What was held out (:data:`HOLDOUT_UNITS`)."""

    def rollouts(self, policy: Policy) -> tuple[EvalResult, list[bool]]:
        """Roll the policy out from every held-out start.

        :param policy: the policy.
        :return: the episodes (through :func:`evaluate`) and, per episode, whether it went
            off the recorded views.
        """
        env: Any = self.env  # the env contract of evaluate(), on the recorded views
        result = evaluate(env, policy, split='held-out', plans=self.plans)
        off = [
            not e.success and not self.env.views.has(e.scene_id, e.views[-1])
            for e in result.episodes
        ]
        return result, off

    def score(self, policy: Policy) -> dict[str, float]:
        """The bag-only figures of a policy.

        :param policy: the policy.
        :return: :data:`BAG_SR` (off-data counted as failure), ``select/bag_sr_optimistic``
            (off-data counted as success: with the pessimistic one, bounds of the live SR of
            these starts), ``select/bag_coverage`` (share of rollouts that stayed on the
            recorded views), ``select/bag_off_data`` (how many did not) and
            ``select/bag_apl`` (mean actions of the successes; NaN without any).
        """
        result, off = self.rollouts(policy)
        n = result.n
        wins = sum(e.success for e in result.episodes)
        n_off = sum(off)
        return {
            BAG_SR: wins / n,
            'select/bag_sr_optimistic': (wins + n_off) / n,
            'select/bag_coverage': (n - n_off) / n,
            'select/bag_off_data': float(n_off),
            'select/bag_apl': float('nan') if result.apl is None else result.apl,
        }

    def describe(self) -> dict[str, Any]:
        """The split, JSON-ready: what was held out and how much of the grid the bags cover."""
        coverage = self.env.views.coverage()
        return {
            'by': self.by,
            'episodes': len(self.held_out),
            'scenes': sorted({e.scene_id for e in self.held_out}),
            'starts': len(self.plans),
            'recorded_views': len(self.env.views),
            'views_per_scene': coverage,
            'grid_views': GRID.n_views,
        }


def train_offline(
    bags: Sequence[str | Path],
    out_dir: str | Path,
    *,
    task: str,
    net: QNetConfig,
    dqn: DQNConfig | None = None,
    config: OfflineConfig | None = None,
    eval_callback: Callable[[DQNAgent, int], Mapping[str, float] | None] | None = None,
    eval_every: int | None = None,
    device: str = 'cpu',
    precision: str = 'fp32',
) -> OfflineResult:
    """Train from bags.

    :param bags: episode bags (folders or ``.mcap`` files).
    :param out_dir: the run folder (must not hold a run).
    :param task: ``aod-map``, ``aod-mop1`` or ``aod-mop2``.
    :param net: network options.
    :param dqn: DQN settings (the replay capacity grows to hold every transition).
    :param config: offline settings.
    :param eval_callback: ``callback(agent, updates_done)`` returning metrics to log.
    :param eval_every: call it every this many updates.
    :param device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (:mod:`bilinear_aod.compute`).
    :param precision: ``fp32``, ``bf16`` or ``auto``; recorded as ``extra.compute``.
    :return: the result.
    :raises OfflineDataError: when the bags hold no trainable episode, or actions that do not
        fit the task's action space.
    :raises ValueError: when ``out_dir`` already holds a run.
    """
    compute = resolve_compute(device, precision)
    cfg = config or OfflineConfig()
    run_dir = Path(out_dir)
    if (run_dir / CHECKPOINT_FILE).exists():
        raise ValueError(f'{run_dir} already holds a run; choose another folder')
    if cfg.holdout and not eval_every:
        raise ValueError('a held-out split (holdout) is scored every eval_every updates: set it')
    variant = task_variant(task)
    tcfg = TaskConfig(variant=variant)
    n_box = tcfg.n_targets if variant == 'mop2' else 0
    obs_shape = observation_shape(cfg.image_size, n_box)
    obs_fn = bag_observation_fn(variant, cfg.image_size, n_box)
    keys = _trainable_episodes(bags, cfg.policies, cfg.namespace)
    if not keys:
        raise OfflineDataError(
            f'no trainable episode in {", ".join(str(b) for b in bags)}; record some with '
            'bilinear-aod collect'
        )
    held = (
        holdout_split(keys, cfg.holdout, cfg.holdout_seed, cfg.holdout_by)
        if cfg.holdout
        else frozenset()
    )
    views = RecordedViews(variant, cfg.image_size, n_box) if held else None
    transitions = []
    plans: dict[tuple[str, tuple[int, ...], int], EpisodePlan] = {}
    by_policy: dict[str, int] = {}
    for bag in bags:
        for ep in iter_episodes(bag, namespace=cfg.namespace):
            if not ep.trainable:
                continue
            if views is not None:
                views.add(ep, bag)
            key = EpisodeKey(str(bag), ep.episode_id, ep.scene_id, ep.policy)
            if cfg.policies is not None and ep.policy not in cfg.policies:
                continue
            if key in held:
                start = ep.views[0].view_index
                plans.setdefault(
                    (ep.scene_id, ep.target_ids, start),
                    EpisodePlan(
                        ep.scene_id, ep.target_ids, start, start_seed(0, ep.scene_id, start)
                    ),
                )
                continue
            bad = [a for a in ep.actions if not 0 <= a < tcfg.n_actions]
            if bad:
                raise OfflineDataError(
                    f'{bag}: episode {ep.episode_id} has action {bad[0]}, outside the '
                    f'{tcfg.n_actions} actions of {task}; record the bag with that variant'
                )
            transitions.extend(episode_transitions(ep, obs_fn))
            by_policy[ep.policy] = by_policy.get(ep.policy, 0) + 1
    selection = None
    if views is not None:
        # a start where the targets are already identified has nothing to score (an episode
        # recorded with start_views='all'); the env refuses it as AODEnv does
        starts = [
            p
            for p in plans.values()
            if views.found_at(p.scene_id, p.start_view, p.targets) != (1 << len(p.targets)) - 1
        ]
        if not starts:
            raise HoldoutError(
                'every held-out episode starts where its targets are already identified: '
                'nothing to select on; record episodes that start unidentified'
            )
        selection = BagSelection(RecordedEnv(views), starts, held, cfg.holdout_by)
    base = dqn or DQNConfig.for_task('aod')
    dqn_cfg = replace(
        base,
        buffer_size=max(base.buffer_size, len(transitions)),
        learning_starts=0,
        per_beta_anneal_episodes=None,
    )
    agent = DQNAgent(
        dqn_cfg,
        net,
        obs_shape,
        tcfg.n_actions,
        compute.torch_device,
        precision=compute.precision,
    )
    for tr in transitions:
        done = tr.terminated or (tr.truncated and not dqn_cfg.bootstrap_on_truncation)
        agent.replay.add(tr.obs, tr.action, tr.reward, tr.next_obs, done)
    run_dir.mkdir(parents=True, exist_ok=True)
    history: list[dict[str, float]] = []
    window: list[dict[str, float]] = []
    t0 = time.perf_counter()
    extra = {
        'offline': {
            **asdict(cfg),
            'bags': [str(b) for b in bags],
            'transitions': len(transitions),
            'episodes_by_policy': by_policy,
            'selection': cfg.best_copies,
            'holdout_split': selection.describe() if selection is not None else None,
        },
        'compute': compute.to_dict(),
    }
    copies = cfg.best_copies
    bests: dict[str, dict[str, float]] = {}
    with (run_dir / OFFLINE_CSV).open('w', newline='') as fh:
        writer: csv.DictWriter | None = None
        for u in tqdm(range(1, cfg.updates + 1), desc=f'offline {task}', disable=not cfg.progress):
            window.append(agent.update())
            if u % cfg.target_sync_updates == 0:
                agent.sync_target()
            if u % cfg.log_every == 0 or u == cfg.updates:
                row = {'updates': float(u), 'seconds': time.perf_counter() - t0}
                for key in window[0]:
                    row[key] = float(np.mean([w[key] for w in window if key in w]))
                window = []
                if eval_every and (u % eval_every == 0 or u == cfg.updates):
                    metrics: dict[str, float] = {}
                    if selection is not None:
                        metrics.update(selection.score(QPolicy(agent.greedy_policy())))
                    if eval_callback is not None:
                        metrics.update(eval_callback(agent, u) or {})
                    row.update(metrics)
                    for folder, metric in copies.items():
                        value = metrics.get(metric)
                        if value is None or (folder in bests and value <= bests[folder][metric]):
                            continue
                        bests[folder] = {'updates': float(u), metric: float(value)}
                        info = {'best': {**bests[folder], 'metric': metric, 'folder': folder}}
                        save_checkpoint(
                            run_dir / folder, agent, task=task, extra={**extra, **info}
                        )
                if writer is None:
                    writer = csv.DictWriter(fh, fieldnames=list(row), extrasaction='ignore')
                    writer.writeheader()
                writer.writerow(row)
                fh.flush()
                history.append(row)
    save_checkpoint(run_dir, agent, task=task, extra=extra)
    return OfflineResult(
        run_dir,
        agent,
        len(transitions),
        by_policy,
        history,
        bests.get(BEST_DIR),
        bests,
        selection.describe() if selection is not None else None,
    )


def _trainable_episodes(
    bags: Sequence[str | Path], policies: tuple[str, ...] | None, namespace: str | None
) -> list[EpisodeKey]:
    return [
        EpisodeKey(str(bag), ep.episode_id, ep.scene_id, ep.policy)
        for bag in bags
        for ep in iter_episodes(bag, images=False, namespace=namespace)
        if ep.trainable and (policies is None or ep.policy in policies)
    ]
