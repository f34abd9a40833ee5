"""The policy node: runs a schedule of episodes, turning each view and detection into a move.

Per episode ``E`` (the protocol :mod:`bilinear_aod.episodes.transitions` rebuilds)::

    /aod/episode       START  step 0, scene, targets, start view, behaviour name
    /aod/view_request  step 0, the start view
        ... /aod/image + /aod/viewpoint + /aod/detection for (E, 0) arrive
    /aod/next_view     step 1: current_index, action_id, direction, step_size,
                       requested_index, Q-values
        ... the view and detection for (E, 1) arrive
    /aod/episode       STEP   step 1: action_id, reward, identified flags
    ...
    /aod/episode       END    success, path_length     (or ERROR / ABORTED)

Targets count as found once a detection of some view of the episode flags them identified
(MOP); the episode succeeds when all are found, and fails after ``max_actions`` actions. The
observation is built with :func:`bilinear_aod.envs.observation.make_observation` from the
received image (and, for MOP2, the targets' boxes from the detection), exactly as the
Gymnasium env builds it, so a policy acts the same in the env and in the graph.

Behaviours are the policies of :mod:`bilinear_aod.envs.baselines`, played as
:func:`bilinear_aod.evaluate.evaluate` plays them: ``checkpoint`` (a trained run folder,
:class:`~bilinear_aod.envs.baselines.QPolicy`, its Q-values in every ``NextView``), ``oracle``
(a shortest path, from the ground truth the node holds), ``random`` (uniform, seeded per
episode from :func:`~bilinear_aod.evaluate.start_seed`), each optionally epsilon-noisy
(:class:`~bilinear_aod.envs.baselines.EpsilonPolicy`). The ``all_starts`` schedule is
:func:`~bilinear_aod.evaluate.start_plans`, the one evaluation runs.

Reliability: a view that does not arrive within ``view_timeout_s`` is requested again once
(``ViewRequest`` for the same step), then the episode ends with ``ERROR`` and the schedule goes
on; an ``ERROR`` from the viewpoint server for the running episode ends it at once. Episode ids
are ``<session>-<n>`` with a random session id per process. The open episode is written to a
small journal file (locked while the process lives); a policy that starts and finds a journal
left by a dead session (``kill -9``) publishes ``ABORTED`` for that episode before its own
first one, and a policy that shuts down mid-episode publishes ``ABORTED`` itself.

With ``require_recorder``, episodes run only while a recorder is matched on ``/aod/episode``
and acknowledges their events: the policy waits for one, pauses when it goes, and runs again
the episode in flight and the finished ones it did not acknowledge.

The parts live beside it: the journal and its lock in :mod:`bilinear_aod.nodes.journal`, the
start-view schedule in :mod:`bilinear_aod.nodes.schedule`, the running episode's state and the
finished episodes in :mod:`bilinear_aod.nodes.episode`, the watch on the recorder in
:mod:`bilinear_aod.nodes.recorder_presence`; this module is the node: start-up, the handlers,
the pauses and the step that turns a complete view into a move.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
import json
import os
from pathlib import Path
import secrets
import time
from typing import Any

import numpy as np

from bilinear_aod.detection import DetectorConfig
from bilinear_aod.envs.baselines import (
    EpsilonPolicy,
    OraclePolicy,
    Policy,
    QPolicy,
    RandomPolicy,
    needs_observation,
)
from bilinear_aod.envs.observation import message_observation
from bilinear_aod.evaluate import rates
from bilinear_aod.interfaces import messages
from bilinear_aod.nodes.base import NodeLogic, Ports
from bilinear_aod.nodes.episode import RunningEpisode, percentiles
from bilinear_aod.nodes.errors import MissingCheckpointError
from bilinear_aod.nodes.guard import InputGuard, InputLimits, clip, session_of
from bilinear_aod.nodes.journal import SessionJournal
from bilinear_aod.nodes.recorder_presence import RecorderPresence
from bilinear_aod.nodes.schedule import SCHEDULES, make_schedule
from bilinear_aod.nodes.sources import check_source, open_dataset
from bilinear_aod.outcome import COUNTED, OUTCOMES, EpisodeOutcome, Outcome
from bilinear_aod.paths import default_data_dir
from bilinear_aod.scenes.dataset import SPLITS, Dataset
from bilinear_aod.task import VARIANTS, SceneTask, TaskConfig

__all__ = [
    'BEHAVIOURS',
    'SCHEDULES',
    'SHIPPED_CHECKPOINT',
    'PolicyNode',
    'PolicyParams',
    'make_schedule',
]

SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / 'data' / 'bilinear_map'
"""The bilinear MAP run folder shipped inside the package (``bilinear_aod/data/bilinear_map``)."""

BEHAVIOURS = ('checkpoint', 'oracle', 'random')
"""Behaviour policies the node can run."""


@dataclass(frozen=True)
class PolicyParams(InputLimits):
    """Parameters of the policy node (with the bounds of :class:`InputLimits`)."""

    behaviour: str = 'checkpoint'
    """``checkpoint`` (a trained Q-network, parameter ``checkpoint``), ``oracle`` or
    ``random``."""
    checkpoint: str = ''
    """Run folder or ``checkpoint.pt`` for ``behaviour=checkpoint``; empty: the bilinear MAP
    checkpoint shipped in the package (:data:`SHIPPED_CHECKPOINT`)."""
    epsilon: float = 0.0
    """Probability of a uniformly random action instead of the behaviour's (epsilon-noisy
    behaviours for collecting data); 0: none."""
    policy_name: str = ''
    """Name recorded in the episode events; empty: the behaviour's (``bilinear``, ``linear``,
    ``oracle``, ``random``, with ``-eps<epsilon>`` when noisy)."""
    source: str = 'bop'
    """Where the scenes, splits, targets and ground truth come from: ``bop`` (the dataset
    folder ``data``) or ``bag`` (the ground truth recorded in the scene bag ``scene_bag``)."""
    data: str = ''
    """Dataset root (scenes, splits, targets, ground truth for the schedule and the oracle);
    empty: the project's default data folder."""
    scene_bag: str = ''
    """Scene bag folder for ``source=bag`` (made by ``bilinear-aod scenes to-bag``)."""
    split: str = 'unseen'
    """Scenes the schedule draws from: ``seen``, ``unseen`` or ``all``."""
    scenes: str = ''
    """Comma-separated scene ids to restrict the split to; empty: the whole split."""
    schedule: str = 'all_starts'
    """``all_starts``: one episode from every start view of every scene, in order (what
    evaluation does); ``random``: ``episodes`` seeded random (scene, start view) draws."""
    episodes: int = 0
    """``random``: number of episodes (required); ``all_starts``: only the first this many
    (0: all)."""
    seed: int = 0
    """Seeds the random schedule and, per episode, the random and epsilon choices."""
    variant: str = ''
    """Task variant ``map``, ``mop1`` or ``mop2``; empty: the checkpoint's, else ``map``."""
    image_size: int = 0
    """Observation side in pixels; 0: the checkpoint's, else 64."""
    max_actions: int = 15
    """Actions per episode before it fails (paper: 15)."""
    n_targets: int = 3
    """MOP: targets per episode."""
    start_views: str = 'unidentified'
    """``unidentified``: episodes start where the targets are not all identified; ``all``."""
    threshold: float = 0.9
    """Detector threshold the schedule and the oracle assume (set it as the detector's)."""
    view_timeout_s: float = 5.0
    """Seconds to wait for a requested view and its detection before asking again once; after
    a second timeout the episode ends with ERROR."""
    startup_timeout_s: float = 30.0
    """Seconds to wait for the viewpoint server, the detector and the recorder to appear
    before starting anyway (with a warning)."""
    start_delay_s: float = 0.5
    """Seconds to wait after they appeared, so that their own discovery completes too."""
    wait_for_recorder: bool = True
    """Wait for a subscriber of ``/aod/episode`` (the recorder) before the first episode."""
    require_recorder: bool = False
    """Run episodes only while a recorder is matched on ``/aod/episode`` and acknowledges
    their events: wait for one before starting, and pause (not fail) when it disappears,
    closing the episode in flight ABORTED and running it again, with every finished episode the
    recorder has not yet acknowledged, once a recorder is back."""
    recorder_ack_timeout_s: float = 1.0
    """``require_recorder``: seconds the recorder has to acknowledge the events written so far
    at each confirmation; a recorder that does not is taken as gone (a killed one stays matched
    until its lease expires)."""
    recorder_confirm_every: int = 20
    """``require_recorder``: finished episodes between two confirmations, at least (and
    ``recorder_confirm_period_s`` seconds; the last episode of the schedule is always
    confirmed). A confirmation blocks until the recorder acknowledges, which takes about one
    DDS heartbeat period (0.1-0.2 s at Cyclone's default, about 0.03 s with the launcher's
    20 ms); the episodes since the last confirmation count only once it succeeds, and run
    again if it fails."""
    recorder_confirm_period_s: float = 5.0
    """``require_recorder``: seconds that must also pass between two confirmations (besides
    ``recorder_confirm_every`` episodes), so that a fast schedule (a replay runs 15 episodes a
    second) confirms every few seconds, not every 1.5 s: a confirmation's heartbeat round
    cost 10 % of a replay's time at 20 episodes. 0: by the episode count alone."""
    exit_when_done: bool = False
    """Exit once the schedule is done (after logging the summary)."""
    journal: str = ''
    """Session journal file (the open episode, for ABORTED after a crash); empty:
    ``~/.cache/bilinear_aod/policy-domain<ROS_DOMAIN_ID>.json``."""
    summary_file: str = ''
    """Write the final summary (SR, APL, every episode, step latencies) here as JSON."""
    device: str = 'cpu'
    """Torch device of the Q-network."""
    backend: str = 'auto'
    """Where Q-values are computed: ``auto`` (ONNX Runtime where installed and checked
    against PyTorch, else PyTorch), ``onnxruntime`` or ``eager`` (PyTorch)."""
    torch_threads: int = 1
    """Torch CPU threads (0: torch's default)."""
    decide_early: bool = True
    """Compute the decision on a view as soon as its image and viewpoint are here, while the
    detector works on the same view in its own process (for observations of the image alone:
    MAP, MOP1). Off where the detector runs in this node's process and thread (a component
    container, ``--compose``): there nothing overlaps, and the decision on a view that
    identifies the target would be computed for nothing."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.behaviour not in BEHAVIOURS:
            raise ValueError(f'behaviour must be one of {", ".join(BEHAVIOURS)}')
        if self.backend not in ('auto', 'onnxruntime', 'eager'):
            raise ValueError('backend must be one of auto, onnxruntime, eager')
        check_source(self.source, self.scene_bag)
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f'epsilon must be in [0, 1], got {self.epsilon}')
        if self.split not in SPLITS:
            raise ValueError(f'split must be one of {", ".join(SPLITS)}, got {self.split!r}')
        if self.schedule not in SCHEDULES:
            raise ValueError(f'schedule must be one of {", ".join(SCHEDULES)}')
        if self.schedule == 'random' and self.episodes < 1:
            raise ValueError('schedule random needs episodes >= 1')
        if self.episodes < 0 or self.image_size < 0 or self.torch_threads < 0:
            raise ValueError('episodes, image_size and torch_threads must be >= 0')
        if self.variant and self.variant not in VARIANTS:
            raise ValueError(f'variant must be one of {", ".join(VARIANTS)} or empty')
        if self.view_timeout_s <= 0 or self.startup_timeout_s < 0 or self.start_delay_s < 0:
            raise ValueError('view_timeout_s must be > 0, the start-up times >= 0')
        if self.recorder_ack_timeout_s <= 0:
            raise ValueError('recorder_ack_timeout_s must be > 0')
        if self.recorder_confirm_every < 1:
            raise ValueError('recorder_confirm_every must be >= 1')
        if self.recorder_confirm_period_s < 0:
            raise ValueError('recorder_confirm_period_s must be >= 0')

    def journal_path(self) -> Path:
        """The journal file in use."""
        if self.journal:
            return Path(self.journal)
        domain = os.environ.get('ROS_DOMAIN_ID', '0').strip() or '0'
        return Path.home() / '.cache' / 'bilinear_aod' / f'policy-domain{domain}.json'


class PolicyNode(NodeLogic):
    """Runs the episode schedule over the graph.

    :param params: its parameters.
    :param ports: its ports.
    :param dataset: the dataset (default: ``params.data``).
    :param greedy: a greedy policy to use instead of loading ``params.checkpoint`` (tests).
    """

    NAME = 'policy'
    PARAMS = PolicyParams
    PUBLISHES = ('view_request', 'next_view', 'episode')
    tick_period_s = 0.1

    def __init__(
        self,
        params: PolicyParams,
        ports: Ports,
        dataset: Dataset | None = None,
        greedy: Any = None,
    ) -> None:
        super().__init__(params, ports)
        self.dataset = dataset or open_dataset(
            params.source, params.data or default_data_dir(), params.scene_bag
        )
        variant, image_size, base = self._load_behaviour(greedy)
        self.config = TaskConfig(
            variant=variant,
            max_actions=params.max_actions,
            n_targets=params.n_targets,
            start_views=params.start_views,
            detector=DetectorConfig(threshold=params.threshold),
        )
        self.image_size = image_size
        inner = getattr(base, 'greedy', None)
        self.backend: str | None = getattr(inner, 'backend', None)
        """Where the Q-network's decisions are computed (``onnxruntime`` or ``eager``;
        ``None`` for the oracle and random behaviours)."""
        self.n_box_channels = self.config.n_targets if variant == 'mop2' else 0
        self.behaviour: Policy = (
            EpsilonPolicy(base, params.epsilon, self.config.n_actions) if params.epsilon else base
        )
        self.policy_name = params.policy_name or self.behaviour.name
        prepare = getattr(self.behaviour, 'prepare', None)
        self._prepare: Callable[[np.ndarray], None] | None = (
            prepare
            if params.decide_early
            and needs_observation(self.behaviour)
            and not self.n_box_channels
            else None
        )
        """Computes a decision ahead (:meth:`QPolicy.prepare`) where the observation is the
        image alone, so that it overlaps the detector's work on the same view."""
        self._tasks: dict[tuple[str, tuple[int, ...]], SceneTask] = {}
        self.schedule = make_schedule(params, self.dataset, self.config, self._task)
        self.session = secrets.token_hex(4)
        """Random id of this process's session: the prefix of its episode ids."""
        self.results: list[EpisodeOutcome] = []
        """Finished episodes, in order."""
        self._running_since: float | None = None
        self._done_at: float | None = None
        self._cpu_since: float | None = None
        self._cpu_done: float | None = None
        self.request_latency_s: list[float] = []
        """Per served view: request published -> image, viewpoint and detection all here."""
        self.view_latency_s: list[float] = []
        """Per served view: request (NextView or ViewRequest) published -> its image and
        viewpoint both here (the view round trip, without the detector)."""
        self.cycle_s: list[float] = []
        """Per step: NextView (or ViewRequest) published -> the next NextView published."""
        self._journal = SessionJournal(params.journal_path())
        self._next = 0
        self._started = 0
        self._run: RunningEpisode | None = None
        self._images: OrderedDict[int, Any] = OrderedDict()
        self._detections: OrderedDict[int, Any] = OrderedDict()
        self.recorder = RecorderPresence(
            ports,
            required=params.require_recorder,
            ack_timeout_s=params.recorder_ack_timeout_s,
            confirm_every=params.recorder_confirm_every,
            confirm_period_s=params.recorder_confirm_period_s,
        )
        """Whether the recorder is there (``require_recorder``), and the pauses for want of it."""
        self._own_errors: set[int] = set()
        self._state = 'waiting'
        self._waiting_since = ports.monotonic()
        self._ready_at = 0.0
        self._closed = False
        self.log.info(
            f'session {self.session}: {len(self.schedule)} episodes of {self.policy_name} '
            f'({variant}, {image_size} px) on {params.split} scenes, schedule {params.schedule}'
            + (f', decisions on {self.backend}' if self.backend else '')
        )

    # -- set-up ------------------------------------------------------------------------------

    def _load_behaviour(self, greedy: Any) -> tuple[str, int, Policy]:
        p = self.params
        variant, image_size = p.variant or 'map', p.image_size or 64
        if p.behaviour == 'oracle':
            return variant, image_size, OraclePolicy(self)
        if p.behaviour == 'random':
            return variant, image_size, RandomPolicy(TaskConfig(variant=variant).n_actions)
        if greedy is None:
            greedy, variant, image_size = _load_checkpoint(p)
        return variant, image_size, QPolicy(greedy, greedy.net.config.kind)

    @property
    def current_task(self) -> SceneTask | None:
        """The task of the running episode (what the oracle reads)."""
        return None if self._run is None else self._run.task

    @property
    def state(self) -> tuple[int, int]:
        """``(view index, found bit mask)`` of the running episode."""
        run = self._run
        return (0, 0) if run is None else (run.view, run.found)

    def _task(self, scene_id: str, targets: tuple[int, ...]) -> SceneTask:
        key = (scene_id, targets)
        if key not in self._tasks:
            self._tasks[key] = SceneTask(self.dataset.scene(scene_id), targets, self.config)
        return self._tasks[key]

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """``image``, ``viewpoint``, ``detection``, and ``episode`` (errors from the server)."""
        return {
            'image': self.on_image,
            'viewpoint': self.on_viewpoint,
            'detection': self.on_detection,
            'episode': self.on_episode,
        }

    @property
    def finished(self) -> bool:
        """Whether the schedule is done."""
        return self._state == 'done'

    @property
    def running_episode(self) -> str | None:
        """Id of the episode in progress."""
        return self._run.episode_id if self._run else None

    # -- start-up ----------------------------------------------------------------------------

    def _peers_ready(self) -> bool:
        m = self.ports.matched
        need = [('pub', 'view_request'), ('pub', 'next_view')]
        need += [('sub', 'image'), ('sub', 'viewpoint'), ('sub', 'detection')]
        if self.params.wait_for_recorder:
            need.append(('pub', 'episode'))
        return all(m(kind, topic) >= 1 for kind, topic in need)

    @property
    def checks(self) -> InputGuard:
        """The checks of incoming messages and their counts (every policy has them)."""
        assert self.guard is not None  # PolicyParams are InputLimits
        return self.guard

    def tick(self) -> None:
        """Start-up, the recorder's presence, then timeouts."""
        now = self.ports.monotonic()
        self.checks.log.flush()
        if self._state == 'waiting':
            ready = self._peers_ready()
            if not ready and now - self._waiting_since >= self.params.startup_timeout_s:
                self.log.warning(
                    f'the viewpoint server, detector or recorder did not appear within '
                    f'{self.params.startup_timeout_s:g} s; starting anyway'
                )
                ready = True
            if ready:
                self._state = 'settling'
                self._ready_at = now
        if self._state == 'paused':
            if not self.recorder.present():
                return
            self.recorder.resume(now)
            self.log.warning('policy: a recorder is matched on episode again: resuming')
            self._state, self._ready_at = 'settling', now
        if self._state == 'settling' and now - self._ready_at >= self.params.start_delay_s:
            first = self._next == 0 and self._run is None
            self._state = 'running'
            if first:
                self._close_dead_session()
                self._running_since = now
                self._cpu_since = time.process_time()
            self._start_next()
            return
        run = self._run
        if self._state != 'running' or run is None:
            return
        if not self.recorder.matched():
            self._pause('the recorder disappeared in the middle of an episode')
            return
        if now < run.deadline:
            return
        missing = _missing_parts(run)
        if not run.retried:
            run.retried = True
            run.clear_step()  # the second answer must be able to complete the step
            run.deadline = now + self.params.view_timeout_s
            self.log.warning(
                f'{run.episode_id}: {missing} for step {run.step} within '
                f'{self.params.view_timeout_s:g} s; requesting it again'
            )
            self._request(run, run.step, run.expected)
            return
        self._end_abnormally(
            messages.ERROR,
            f'policy: {missing} for step {run.step} within {self.params.view_timeout_s:g} s, '
            'asked twice',
        )
        self._start_next()

    # -- the recorder ------------------------------------------------------------------------

    def _requeue_unconfirmed(self, n: int, why: str) -> None:
        """The ``n`` finished episodes the recorder has not acknowledged do not count: run them
        again (they are the last ones finished, so their plans are just before ``_next``)."""
        if not n:
            return
        for result in self.results[len(self.results) - n :]:
            result.outcome, result.message = Outcome.ABORTED, f'policy: {why}; it will run again'
        self._next -= n
        self.log.warning(
            f'{n} finished episode(s) not acknowledged by the recorder ({why}) will run again'
        )

    def _pause(self, why: str) -> None:
        """Stop running episodes until a recorder is back; re-run the one in flight and those
        the recorder has not acknowledged."""
        self._requeue_unconfirmed(self.recorder.pause(), why)
        self._state = 'paused'
        text = f'policy: {why}: pausing until a recorder is matched on episode'
        if self._run is not None:
            self._next -= 1  # its plan runs again, under a new episode id
            self._end_abnormally(messages.ABORTED, f'{text}; this episode will run again')
        else:
            self.log.warning(text)

    def _close_dead_session(self) -> None:
        state = self._journal.read()
        if state is None:
            return
        text = (
            f'policy: episode left open by session {state.get("session", "?")} (pid '
            f'{state.get("pid", "?")}), which stopped without closing it; closed by session '
            f'{self.session}'
        )
        self.log.warning(f'{state.get("episode_id", "?")}: {text}')
        self.publish(
            'episode',
            messages.episode_event(
                self.ports.now_ns(),
                messages.ABORTED,
                episode_id=str(state.get('episode_id', '')),
                scene_id=str(state.get('scene_id', '')),
                target_ids=[int(t) for t in state.get('targets', [])],
                step=int(state.get('step', 0)),
                view_index=int(state.get('view_index', 0)),
                identified=[bool(x) for x in state.get('identified', [])],
                policy=str(state.get('policy', '')),
                message=text,
            ),
        )
        self._journal.clear()

    # -- episodes ----------------------------------------------------------------------------

    def _start_next(self) -> None:
        while self._next < len(self.schedule):
            if not self.recorder.matched():
                self._pause('no recorder matched on episode')
                return
            plan = self.schedule[self._next]
            self._next += 1
            self._started += 1
            task = self._task(plan.scene_id, plan.targets)
            run = RunningEpisode(plan, f'{self.session}-{self._started:05d}', task)
            run.view = run.expected = plan.start_view
            run.views = [plan.start_view]
            self._run = run
            self.behaviour.reset(plan.seed)
            self._write_journal(run)  # first: a crash after START must leave it behind
            self.publish(
                'episode',
                self._event(messages.START, run, view_index=plan.start_view),
            )
            self._request(run, 0, plan.start_view)
            return
        self._run = None
        self._finish_schedule()

    def _request(self, run: RunningEpisode, step: int, index: int) -> None:
        now = self.ports.monotonic()
        run.requested_at = now
        if step == 0:
            run.cycle_at = now
        run.deadline = now + self.params.view_timeout_s
        stamp = self.ports.now_ns()
        run.request_stamps.add(stamp)
        self.publish(
            'view_request',
            messages.view_request(
                stamp,
                episode_id=run.episode_id,
                step=step,
                scene_id=run.plan.scene_id,
                index=index,
            ),
        )

    def _event(self, event: int, run: RunningEpisode, **fields: Any) -> Any:
        values: dict[str, Any] = {
            'episode_id': run.episode_id,
            'scene_id': run.plan.scene_id,
            'target_ids': run.plan.targets,
            'step': len(run.actions),
            'view_index': run.view,
            'identified': run.identified(),
            'policy': self.policy_name,
        }
        values.update(fields)
        return messages.episode_event(self.ports.now_ns(), event, **values)

    def on_image(self, msg: Any) -> None:
        """Keep an image until its viewpoint names it (the guard dropped malformed ones)."""
        stamp = messages.stamp_ns(msg)
        run = self._run
        waiting = run is not None and run.viewpoint is not None and run.image is None
        if waiting and messages.stamp_ns(run.viewpoint) == stamp:
            run.image = msg
            self._time_view(run)
            self._prefetch(run)
            self._advance()
            return
        self._images[stamp] = msg
        while len(self._images) > 8:
            self._images.popitem(last=False)

    def on_viewpoint(self, msg: Any) -> None:
        """Take the viewpoint of the awaited view."""
        run = self._awaited(msg)
        if run is None or run.viewpoint is not None:
            self._unasked('viewpoint', msg)
            return
        if int(msg.index) != run.expected or msg.scene_id != run.plan.scene_id:
            self.checks.reject(
                'view that was not asked for',
                f'a viewpoint for {run.episode_id} step {run.step}: view '
                f'{clip(msg.scene_id, 40)}/{msg.index}, expected '
                f'{run.plan.scene_id}/{run.expected}',
            )
            return
        run.viewpoint = msg
        run.image = self._images.pop(messages.stamp_ns(msg), None)
        self._time_view(run)
        self._match_detection(run)
        self._prefetch(run)
        self._advance()

    def _prefetch(self, run: RunningEpisode) -> None:
        """Build the observation of a view whose image and viewpoint are here and prepare the
        decision on it, while the detector works on the same view (its detection decides only
        whether the episode ends; an observation that needs its boxes, MOP2, waits for it)."""
        if (
            self._prepare is None
            or run.image is None
            or run.viewpoint is None
            or run.detection is not None
            or run.observation is not None
        ):
            return
        run.observation = self._observation(run)
        self._prepare(run.observation)

    def _time_view(self, run: RunningEpisode) -> None:
        if run.image is not None and run.viewpoint is not None and not run.view_timed:
            run.view_timed = True
            self.view_latency_s.append(self.ports.monotonic() - run.requested_at)

    def on_detection(self, msg: Any) -> None:
        """Keep a detection of the awaited step until the viewpoint it answers is here.

        A detection counts only if it answers the view this policy received for the step:
        the viewpoint's header stamp (which the image shares) and its view index.
        """
        run = self._awaited(msg)
        if run is None:
            self._unasked('detection', msg)
            return
        self._detections[messages.stamp_ns(msg)] = msg
        while len(self._detections) > 8:
            _, old = self._detections.popitem(last=False)
            self._reject_detection(old)
        self._match_detection(run)
        self._advance()

    def _match_detection(self, run: RunningEpisode) -> None:
        if run.viewpoint is None or run.detection is not None:
            return
        det = self._detections.pop(messages.stamp_ns(run.viewpoint), None)
        if det is None:
            return
        if int(det.view_index) != run.expected or det.scene_id != run.plan.scene_id:
            self._reject_detection(det)
            return
        run.detection = det

    def _reject_detection(self, det: Any) -> None:
        self.checks.reject(
            'detection that answers no view of this policy',
            f'a detection for {clip(det.episode_id, 40)} step {det.step}, view '
            f'{clip(det.scene_id, 40)}/{det.view_index}, stamp {messages.stamp_ns(det)}',
        )

    def on_episode(self, msg: Any) -> None:
        """End the running episode when the viewpoint server reports an error for it.

        The ERROR counts only if it answers a request this policy published for the awaited
        step (the server stamps its ERROR with the request's header stamp).
        """
        run = self._run
        if int(msg.event) != messages.ERROR or messages.stamp_ns(msg) in self._own_errors:
            return
        if run is None or msg.episode_id != run.episode_id:
            self._unasked('ERROR', msg)
            return
        if int(msg.step) != run.step or messages.stamp_ns(msg) not in run.request_stamps:
            self.checks.reject(
                'ERROR that answers no request of this policy',
                f'an ERROR for {run.episode_id} step {msg.step}: {clip(msg.message)}',
            )
            return
        self.log.error(f'{run.episode_id}: {clip(msg.message, 300)}')
        self._finish(run, Outcome.ERROR, msg.message)
        self._start_next()

    def _unasked(self, what: str, msg: Any) -> None:
        """Count an answer naming this session's episode that answers nothing awaited now.

        Answers for other sessions' episodes are theirs (another policy on the graph) and
        pass unremarked; one for an episode of this session is late (after a retry) or forged.
        """
        if session_of(str(msg.episode_id)) != self.session:
            return
        self.checks.reject(
            f'{what} that answers nothing this policy awaits',
            f'a {what} for {clip(msg.episode_id, 40)} step {msg.step}',
        )

    def _awaited(self, msg: Any) -> RunningEpisode | None:
        run = self._run
        if run is None or msg.episode_id != run.episode_id or int(msg.step) != run.step:
            return None
        return run

    def _advance(self) -> None:
        run = self._run
        if run is None or run.viewpoint is None or run.image is None or run.detection is None:
            return
        now = self.ports.monotonic()
        self.request_latency_s.append(now - run.requested_at)
        step = run.step
        run.view = run.expected
        run.found |= messages.identified_mask(run.detection, run.plan.targets)
        cfg = self.config
        success = run.found == run.task.all_found
        step_event = None
        if step > 0:
            failed = not success and step >= cfg.max_actions
            reward = (
                cfg.reward_success
                if success
                else cfg.reward_failure
                if failed
                else cfg.reward_step
            )
            step_event = self._event(messages.STEP, run, action_id=run.actions[-1], reward=reward)
        if success or step >= cfg.max_actions:
            if step_event is not None:
                self.publish('episode', step_event)
            self.publish(
                'episode',
                self._event(messages.END, run, success=success, path_length=step),
            )
            self._finish(run, Outcome.SUCCESS if success else Outcome.FAILURE)
            # it counts once the recorder acknowledges its events, or runs again
            if not self.recorder.episode_finished(last=self._next >= len(self.schedule)):
                self._pause("the recorder did not acknowledge the episodes' events")
                return
            self._start_next()
            return
        obs = run.observation
        if obs is None and needs_observation(self.behaviour):
            obs = self._observation(run)
        info = {
            'scene_id': run.plan.scene_id,
            'view_index': run.view,
            'targets': list(run.plan.targets),
            'step': step,
        }
        action = self.behaviour.act(obs, info)  # type: ignore[arg-type]
        q = np.asarray(getattr(self.behaviour, 'last_q', np.zeros(0, np.float32)))
        act = cfg.actions[int(action)]
        target = run.task.move(run.view, int(action))
        run.actions.append(int(action))
        run.views.append(target)
        run.step, run.expected = step + 1, target
        run.clear_step()
        run.retried = False
        for stamp, det in list(self._detections.items()):
            if det.episode_id == run.episode_id and int(det.step) == step:
                del self._detections[stamp]  # a second answer for the completed step
                self._reject_detection(det)
        if step > 0:
            self.cycle_s.append(now - run.cycle_at)
        run.cycle_at = run.requested_at = now
        run.deadline = now + self.params.view_timeout_s
        stamp = self.ports.now_ns()
        run.request_stamps = {stamp}
        self.publish(
            'next_view',
            messages.next_view(
                stamp,
                episode_id=run.episode_id,
                step=step + 1,
                scene_id=run.plan.scene_id,
                current_index=run.view,
                action_id=int(action),
                direction=act.direction_index,
                step_size=act.step_size,
                requested_index=target,
                q_values=q,
            ),
        )
        # the view is requested first, so that the server works while the rest is sent
        if step_event is not None:
            self.publish('episode', step_event)
        self._write_journal(run)

    def _observation(self, run: RunningEpisode) -> np.ndarray:
        return message_observation(
            messages.image_array(run.image),
            self.image_size,
            run.detection,
            run.plan.targets,
            run.found,
            self.n_box_channels,
        )

    def _end_abnormally(self, event: int, message: str) -> None:
        run = self._run
        if run is None:
            return
        self.log.error(f'{run.episode_id}: {message}')
        closing = self._event(event, run, message=message)
        self._own_errors.add(messages.stamp_ns(closing))  # it comes back on our own reader
        self.publish('episode', closing)
        self._finish(run, Outcome.ERROR if event == messages.ERROR else Outcome.ABORTED, message)

    def _finish(self, run: RunningEpisode, outcome: Outcome, message: str = '') -> None:
        views = run.views if outcome in COUNTED else run.views[: run.step]
        self.results.append(
            EpisodeOutcome(
                run.plan.scene_id,
                run.plan.start_view,
                run.plan.targets,
                outcome,
                len(run.actions),
                tuple(views),
                tuple(run.actions),
                episode_id=run.episode_id,
                message=message,
            )
        )
        self._run = None
        self._journal.clear()
        for stamp, det in list(self._detections.items()):
            if det.episode_id == run.episode_id:  # never matched a view of the episode
                del self._detections[stamp]
                self._reject_detection(det)

    # -- the end -----------------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """SR and APL over the finished episodes, the outcomes, and the step latencies.

        :return: a JSON-ready dict.
        """
        counted = [r for r in self.results if r.counted]
        figures = rates((r.success, r.path_length) for r in counted)
        outcomes = {str(k): sum(r.outcome == k for r in self.results) for k in OUTCOMES}
        return {
            'policy': self.policy_name,
            'backend': self.backend,
            'session': self.session,
            'split': self.params.split,
            'variant': self.config.variant,
            'episodes': len(self.results),
            'scheduled': len(self.schedule),
            'rejected': dict(sorted(self.checks.rejected.items())),
            'recorder_pauses': self.recorder.pauses,
            'recorder_confirmations': self.recorder.confirmations,
            'paused_s': self.recorder.paused_s,
            'running_s': self._running_s(),
            'running_cpu_s': self._running_cpu_s(),
            'counted': len(counted),
            'outcomes': outcomes,
            'sr': figures.sr,
            'apl': figures.apl,
            'apl_all': figures.apl_all,
            'latency_s': {
                'request_to_view': percentiles(self.view_latency_s),
                'request_to_detection': percentiles(self.request_latency_s),
                'step_cycle': percentiles(self.cycle_s),
            },
            'results': [r.as_dict() for r in self.results],
        }

    def _running_cpu_s(self) -> float | None:
        """CPU seconds of this process (every node it hosts, all threads) while running."""
        if self._cpu_since is None:
            return None
        end = self._cpu_done if self._cpu_done is not None else time.process_time()
        return end - self._cpu_since

    def _running_s(self) -> float | None:
        """Seconds from the first episode's start to the schedule's end (or now)."""
        if self._running_since is None:
            return None
        end = self._done_at if self._done_at is not None else self.ports.monotonic()
        return end - self._running_since

    def _finish_schedule(self) -> None:
        if self._state == 'done':
            return
        self._state = 'done'
        self._done_at = self.ports.monotonic()
        self._cpu_done = time.process_time()
        s = self.summary()
        sr = 'n/a' if s['sr'] is None else f'{s["sr"]:.1%}'
        apl = 'n/a' if s['apl'] is None else f'{s["apl"]:.2f}'
        cycle = s['latency_s']['step_cycle']
        self.log.info(
            f'summary: {s["episodes"]} episodes of {s["policy"]} on {s["split"]} scenes: '
            f'SR {sr}, APL {apl} ({s["outcomes"]}); step cycle p50 '
            f'{_ms(cycle["p50"])}, p99 {_ms(cycle["p99"])}'
        )
        if self.params.summary_file:
            path = Path(self.params.summary_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f'.{path.name}.tmp')
            tmp.write_text(json.dumps(s, indent=2) + '\n', encoding='utf-8')
            os.replace(tmp, path)

    def close(self) -> None:
        """Mark the running episode ABORTED and release the journal."""
        if self._closed:
            return
        self._closed = True
        if self._run is not None:
            self._end_abnormally(messages.ABORTED, 'policy: shut down in the middle of an episode')
        self.checks.log.flush(everything=True)
        if self.checks.rejected:
            self.log.info(f'rejected: {dict(sorted(self.checks.rejected.items()))}')
        self._journal.release()

    def _write_journal(self, run: RunningEpisode) -> None:
        state = {
            'session': self.session,
            'pid': os.getpid(),
            'episode_id': run.episode_id,
            'scene_id': run.plan.scene_id,
            'targets': list(run.plan.targets),
            'step': len(run.actions),
            'view_index': run.view,
            'identified': run.identified(),
            'policy': self.policy_name,
        }
        self._journal.write(state)


def _load_checkpoint(p: PolicyParams) -> tuple[Any, str, int]:
    import torch

    from bilinear_aod.agents.checkpoint import load_policy, read_run_config

    if p.torch_threads:
        torch.set_num_threads(p.torch_threads)
    path = Path(p.checkpoint) if p.checkpoint else SHIPPED_CHECKPOINT
    if not p.checkpoint and not (path / 'checkpoint.pt').is_file():
        raise MissingCheckpointError(path)
    cfg = read_run_config(path)
    if not cfg.task.startswith('aod-'):
        raise ValueError(f'{p.checkpoint} was trained on {cfg.task!r}, not an AOD task')
    variant = cfg.task.split('-', 1)[1]
    if p.variant and p.variant != variant:
        raise ValueError(f'{p.checkpoint} is a {variant} policy, not {p.variant}')
    size = cfg.obs_shape[1]
    if p.image_size and p.image_size != size:
        raise ValueError(f'{p.checkpoint} takes {size} px observations, not {p.image_size}')
    greedy = load_policy(path, device=p.device, backend=p.backend)  # type: ignore[arg-type]
    return greedy, variant, size


def _ms(value: float | None) -> str:
    return 'n/a' if value is None else f'{value * 1e3:.2f} ms'


def _missing_parts(run: RunningEpisode) -> str:
    """What a timed-out step lacks, in words: ``no detection (image and viewpoint came)``, so
    that the log names the node that did not answer (the detector when only it is missing)."""
    parts = {'image': run.image, 'viewpoint': run.viewpoint, 'detection': run.detection}
    absent = [name for name, value in parts.items() if value is None]
    came = [name for name, value in parts.items() if value is not None]
    if not absent:
        return 'no complete view'
    text = 'no ' + (absent[0] if len(absent) == 1 else f'{", ".join(absent[:-1])} or {absent[-1]}')
    return f'{text} ({" and ".join(came)} came)' if came else text
