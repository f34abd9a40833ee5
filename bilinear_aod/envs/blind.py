"""Image-blind baselines: policies fitted on the seen scenes that never look at an image.

A learning result means something only beside the strongest naive policy. A policy that
knows the start view and counts its steps, but never sees the image or a detection, plays
the same action sequence in every scene from a given start view; the grid's moves are
deterministic, so such a policy is exactly a table ``start view -> action sequence``. Where a
blind policy fitted on the seen scenes does well on the unseen ones, the benchmark does not
need vision, and no success rate on it says anything about a network's representation.

Three kinds, each fitted by :func:`fit_blind` on the seen split's :class:`SceneTask` s:

- ``sweep``: the best single rule "``k`` moves of action ``a``, then action ``b`` repeated"
  (``k`` = 0..3, every pair of actions), one rule for every start view;
- ``open-loop``: one fixed sequence of up to ``max_actions`` actions per start view, found by
  beam search maximising the number of seen scenes it solves from that view (ties broken by
  targets found, then by views covered); where no seen scene starts at a view, the best sweep;
- ``open-loop-rot``: as ``open-loop``, fitted on the seen scenes turned through every azimuth
  step of the grid (18 copies of each). It uses what a blind designer knows of the set's
  symmetry (targets may stand at any azimuth) and is the strongest of the three on sets
  whose layouts are spread uniformly in azimuth.

:class:`BlindPolicy` plays a fitted :class:`BlindPlan` through the Gymnasium env like any
other :class:`~bilinear_aod.envs.baselines.Policy`: it reads ``info['view_index']`` and
``info['step']`` only, never the observation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from bilinear_aod.catalog import BLIND_KINDS
from bilinear_aod.detection import DetectorStub
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.task import SceneTask, TaskConfig, next_views

__all__ = [
    'BLIND_KINDS',
    'BlindPlan',
    'BlindPolicy',
    'blind_baselines',
    'fit_blind',
    'fit_open_loop',
    'fit_sweep',
    'plan_outcomes',
    'split_tasks',
]

_SWEEP_PREFIX = (0, 1, 2, 3)
"""Lengths ``k`` of the sweep rule's first leg."""


@dataclass(frozen=True)
class BlindPlan:
    """A fitted image-blind policy: an action sequence per start view."""

    name: str
    """Baseline name (one of :data:`BLIND_KINDS`)."""
    n_actions: int
    """Size of the action space the plan was fitted for."""
    default: tuple[int, ...]
    """Sequence played from a start view with no entry in :attr:`sequences`."""
    sequences: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    """Start view index -> actions, in order."""
    fit_success: float = float('nan')
    """Success rate on the episodes it was fitted on."""
    description: str = ''
    """Human-readable summary (e.g. the sweep rule)."""

    def sequence(self, start_view: int) -> tuple[int, ...]:
        """The actions played from a start view.

        :param start_view: view index.
        :return: the sequence.
        """
        return self.sequences.get(int(start_view), self.default)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            'name': self.name,
            'n_actions': self.n_actions,
            'default': list(self.default),
            'sequences': {str(k): list(v) for k, v in sorted(self.sequences.items())},
            'fit_success': self.fit_success,
            'description': self.description,
        }


class BlindPolicy:
    """Plays a :class:`BlindPlan`: knows the start view and its step count, nothing else."""

    needs_observation = False

    def __init__(self, plan: BlindPlan) -> None:
        """Wrap a fitted plan.

        :param plan: the plan.
        """
        self.plan = plan
        self.name = plan.name
        self._sequence: tuple[int, ...] = plan.default

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reseed: the plan is deterministic."""

    def act(self, obs: Any, info: Mapping[str, Any]) -> int:
        """The plan's action at this step.

        :param obs: ignored (the policy is blind).
        :param info: the env's info; only ``step`` and, at step 0, ``view_index`` are read.
        :return: action id.
        """
        step = int(info['step'])
        if step == 0:
            self._sequence = self.plan.sequence(int(info['view_index']))
        if not self._sequence:
            return 0
        return int(self._sequence[min(step, len(self._sequence) - 1)])


# -- fitting ------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Episodes:
    """The fitting episodes as arrays: per scene its view bits, start mask and goal."""

    bits: np.ndarray
    """``(S, V)`` int64: targets identified at each view."""
    starts: np.ndarray
    """``(S, V)`` bool: the view is a start view of the scene."""
    full: int
    """Bit mask with every target found (the same for all scenes)."""
    nxt: np.ndarray
    """``(V, A)`` the move table."""
    max_actions: int
    """Action limit."""


def _episodes(tasks: Sequence[SceneTask], rotate: bool = False) -> _Episodes:
    if not tasks:
        raise ValueError('fitting a blind policy needs at least one seen scene')
    cfg = tasks[0].config
    grid = tasks[0].scene.grid
    fulls = {t.all_found for t in tasks}
    if len(fulls) != 1 or any(t.config.actions != cfg.actions for t in tasks):
        raise ValueError('all scenes of a blind fit need the same targets count and actions')
    bits = np.stack([t.view_bits for t in tasks])
    starts = np.zeros(bits.shape, dtype=bool)
    for i, t in enumerate(tasks):
        starts[i, t.start_views()] = True
    if rotate:
        rows, cols = grid.n_rows, grid.n_cols

        def turned(a: np.ndarray) -> np.ndarray:
            grid_a = a.reshape(len(tasks), rows, cols)
            return np.concatenate([np.roll(grid_a, k, axis=2) for k in range(cols)]).reshape(
                -1, rows * cols
            )

        bits, starts = turned(bits), turned(starts)
    return _Episodes(bits, starts, fulls.pop(), next_views(grid, cfg), cfg.max_actions)


def _rollout_views(nxt: np.ndarray, seqs: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Views visited by each sequence from each start: ``(R, V, T)``."""
    cur = np.broadcast_to(start[None, :], (seqs.shape[0], start.size)).copy()
    out = np.empty((seqs.shape[0], start.size, seqs.shape[1]), dtype=np.int64)
    for t in range(seqs.shape[1]):
        cur = nxt[cur, seqs[:, t][:, None]]
        out[:, :, t] = cur
    return out


def _success_times(ep: _Episodes, views: np.ndarray) -> np.ndarray:
    """First step (1-based) at which each scene succeeds, 0 if never: ``(R, S, V)``.

    :param ep: the episodes.
    :param views: ``(R, V, T)`` visited views per sequence and start view.
    """
    R, V, T = views.shape
    start_bits = ep.bits[:, None, :]  # (S, 1, V) found at the start view
    found = np.broadcast_to(start_bits, (ep.bits.shape[0], R, V)).copy()
    when = np.zeros(found.shape, dtype=np.int64)
    for t in range(T):
        found |= ep.bits[:, views[:, :, t]]  # (S, R, V)
        hit = (found == ep.full) & (when == 0)
        when[hit] = t + 1
    return when.transpose(1, 0, 2)


def _sweep_rules(n_actions: int, length: int) -> tuple[np.ndarray, list[str]]:
    rules, names = [], []
    for k in _SWEEP_PREFIX:
        for a in range(n_actions) if k else (0,):
            for b in range(n_actions):
                seq = [a] * k + [b] * (length - k)
                rules.append(seq[:length])
                names.append(
                    f'{k} x action {a}, then action {b} repeated' if k else f'{b} repeated'
                )
    return np.asarray(rules, dtype=np.int64), names


def fit_sweep(tasks: Sequence[SceneTask]) -> BlindPlan:
    """The best sweep rule on the given (seen) scenes.

    :param tasks: the scenes' tasks, all of one variant.
    :return: the plan (one sequence for every start view).
    """
    ep = _episodes(tasks)
    n_actions = ep.nxt.shape[1]
    rules, names = _sweep_rules(n_actions, ep.max_actions)
    V = ep.nxt.shape[0]
    views = _rollout_views(ep.nxt, rules, np.arange(V))
    when = _success_times(ep, views)  # (R, S, V)
    ok = (when > 0) & ep.starts[None]
    score = ok.sum(axis=(1, 2))
    best = int(np.argmax(score))
    n = int(ep.starts.sum())
    return BlindPlan(
        name='sweep',
        n_actions=n_actions,
        default=tuple(int(a) for a in rules[best]),
        fit_success=float(score[best] / n) if n else float('nan'),
        description=names[best],
    )


def fit_open_loop(
    tasks: Sequence[SceneTask],
    rotate: bool = False,
    beam: int = 48,
    progress: bool = False,
) -> BlindPlan:
    """One action sequence per start view, by beam search on the given (seen) scenes.

    For each start view the search keeps the ``beam`` best partial sequences, ranked by the
    number of scenes they solve (from that start view), then by the targets found in the
    unsolved ones, then by the distinct views visited; the best full-length sequence wins.

    :param tasks: the scenes' tasks, all of one variant.
    :param rotate: also fit on every azimuth rotation of each scene (``open-loop-rot``).
    :param beam: beam width.
    :param progress: show a progress bar over start views.
    :return: the plan.
    """
    if beam < 1:
        raise ValueError(f'beam must be >= 1, got {beam}')
    sweep = fit_sweep(tasks)
    ep = _episodes(tasks, rotate=rotate)
    V, A = ep.nxt.shape
    T = ep.max_actions
    popcount = np.array([bin(m).count('1') for m in range(ep.full + 1)], dtype=np.int64)
    sequences: dict[int, tuple[int, ...]] = {}
    solved = total = 0
    name = 'open-loop-rot' if rotate else 'open-loop'
    for v in tqdm(range(V), desc=f'fit {name}', disable=not progress, unit='view'):
        members = np.flatnonzero(ep.starts[:, v])
        if members.size == 0:
            continue
        bits = ep.bits[members]  # (M, V)
        # Beam state: sequences (B, t), current view (B,), found per scene (B, M), visited.
        seqs = np.zeros((1, 0), dtype=np.int64)
        cur = np.array([v])
        found = bits[:, v][None, :].copy()
        visited = np.zeros((1, V), dtype=bool)
        visited[0, v] = True
        for _t in range(T):
            nv = ep.nxt[cur]  # (B, A)
            cand_found = found[:, None, :] | bits[:, nv].transpose(1, 2, 0)  # (B, A, M)
            done = (cand_found == ep.full).sum(axis=2)
            partial = popcount[cand_found].sum(axis=2)
            fresh = ~visited[np.arange(cur.size)[:, None], nv]
            cover = visited.sum(axis=1)[:, None] + fresh
            key = (done * (ep.full.bit_length() * members.size + 1) + partial) * (V + 1) + cover
            flat = key.ravel()
            order = np.argsort(-flat, kind='stable')
            # Keep distinct (view, found) states only: equal states have equal futures.
            chosen, seen_states = [], set()
            for idx in order:
                b, a = divmod(int(idx), A)
                state = (int(nv[b, a]), cand_found[b, a].tobytes())
                if state in seen_states:
                    continue
                seen_states.add(state)
                chosen.append((b, a))
                if len(chosen) == beam:
                    break
            bi = np.array([c[0] for c in chosen])
            ai = np.array([c[1] for c in chosen])
            seqs = np.concatenate([seqs[bi], ai[:, None]], axis=1)
            cur = nv[bi, ai]
            found = cand_found[bi, ai]
            visited = visited[bi].copy()
            visited[np.arange(cur.size), cur] = True
        best_done = (found == ep.full).sum(axis=1)
        best = int(np.argmax(best_done))
        sequences[v] = tuple(int(a) for a in seqs[best])
        solved += int(best_done[best])
        total += members.size
    return BlindPlan(
        name=name,
        n_actions=A,
        default=sweep.default,
        sequences=sequences,
        fit_success=solved / total if total else float('nan'),
        description=f'beam {beam}' + (', fitted on 18 azimuth rotations' if rotate else ''),
    )


def fit_blind(
    kind: str, tasks: Sequence[SceneTask], progress: bool = False, beam: int = 48
) -> BlindPlan:
    """Fit an image-blind baseline by name.

    :param kind: one of :data:`BLIND_KINDS`.
    :param tasks: the seen scenes' tasks.
    :param progress: show a progress bar.
    :param beam: beam width of the open-loop searches.
    :return: the plan.
    :raises ValueError: for an unknown kind.
    """
    if kind == 'sweep':
        return fit_sweep(tasks)
    if kind == 'open-loop':
        return fit_open_loop(tasks, beam=beam, progress=progress)
    if kind == 'open-loop-rot':
        return fit_open_loop(tasks, rotate=True, beam=beam, progress=progress)
    raise ValueError(f'unknown blind baseline {kind!r}; expected one of {BLIND_KINDS}')


def plan_outcomes(plan: BlindPlan, task: SceneTask) -> tuple[np.ndarray, np.ndarray]:
    """Exact outcome of a plan from every start view of a scene, without running the env.

    :param plan: the plan.
    :param task: the scene's task (same action space as the plan).
    :return: per start view (as :meth:`SceneTask.start_views` orders them), success (bool)
        and path length (actions taken; ``max_actions`` for a failure).
    """
    if plan.n_actions != task.config.n_actions:
        raise ValueError(
            f'plan {plan.name!r} has {plan.n_actions} actions, the task {task.config.n_actions}'
        )
    starts = task.start_views()
    T = task.config.max_actions
    success = np.zeros(starts.size, dtype=bool)
    length = np.full(starts.size, T, dtype=np.int64)
    for i, v in enumerate(starts):
        view, found = int(v), task.found_at(int(v))
        seq = plan.sequence(view)
        for t in range(T):
            a = seq[min(t, len(seq) - 1)] if seq else 0
            view = task.move(view, int(a))
            found = task.found_at(view, found)
            if found == task.all_found:
                success[i], length[i] = True, t + 1
                break
    return success, length


def split_tasks(dataset: Dataset, split: str, config: TaskConfig) -> list[SceneTask]:
    """The tasks of one split's scenes under the given settings.

    :param dataset: the dataset.
    :param split: ``seen``, ``unseen`` or ``all``.
    :param config: task settings (variant, detector).
    :return: one task per scene, in scene order.
    """
    detector = DetectorStub(config.detector)
    return [
        SceneTask(scene, config.episode_targets(dataset.targets(scene.scene_id)), config, detector)
        for scene in dataset.split(split)
    ]


def blind_baselines(
    dataset: Dataset,
    config: TaskConfig,
    kinds: Sequence[str] = BLIND_KINDS,
    splits: Sequence[str] = ('seen', 'unseen'),
    progress: bool = False,
) -> dict[str, dict[str, Any]]:
    """Fit every image-blind baseline on the seen split and score it exactly on each split.

    :param dataset: the dataset (needs a seen split).
    :param config: task settings.
    :param kinds: the baselines.
    :param splits: the splits to score.
    :param progress: show a progress bar.
    :return: ``{kind: {'plan': description, split: {'episodes', 'sr', 'apl'}}}`` plus a
        ``'best'`` entry naming, per split, the baseline with the highest SR there.
    :raises ValueError: when the dataset has no seen scenes.
    """
    if not dataset.splits.get('seen'):
        raise ValueError(
            f'{dataset.root} has no seen split: blind baselines are fitted on the seen scenes'
        )
    fit_on = split_tasks(dataset, 'seen', config)
    scored = {sp: split_tasks(dataset, sp, config) for sp in splits if dataset.split(sp)}
    out: dict[str, dict[str, Any]] = {}
    for kind in kinds:
        plan = fit_blind(kind, fit_on, progress=progress)
        row: dict[str, Any] = {'plan': plan.description}
        for sp, tasks in scored.items():
            res = [plan_outcomes(plan, t) for t in tasks]
            ok = np.concatenate([r[0] for r in res]) if res else np.zeros(0, bool)
            length = np.concatenate([r[1] for r in res]) if res else np.zeros(0, int)
            row[sp] = {
                'episodes': int(ok.size),
                'sr': float(ok.mean()) if ok.size else float('nan'),
                'apl': float(length[ok].mean()) if ok.any() else float('nan'),
            }
        out[kind] = row
    out['best'] = {
        sp: max(kinds, key=lambda k: out[k][sp]['sr'] if np.isfinite(out[k][sp]['sr']) else -1)
        for sp in scored
    }
    return out
