"""Image-blind baselines: fitted on the seen scenes only, they never read an observation."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import pytest

from bilinear_aod.catalog import BLIND_KINDS
from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import make_baseline
from bilinear_aod.envs.blind import (
    BlindPolicy,
    blind_baselines,
    fit_blind,
    fit_open_loop,
    fit_sweep,
    plan_outcomes,
    split_tasks,
)
from bilinear_aod.evaluate import evaluate
from bilinear_aod.scenes import load_dataset
from bilinear_aod.scenes.grid import GRID
from bilinear_aod.task import SceneTask, TaskConfig, next_views


class _Task:
    """A scene task given by its view bits alone (what the fits read of a SceneTask)."""

    def __init__(self, bits: np.ndarray, config: TaskConfig) -> None:
        self.view_bits = np.asarray(bits, dtype=np.int64)
        self.config = config
        self.all_found = (1 << len(config.episode_targets((1, 2, 3)))) - 1
        self._next = next_views(GRID, config)

        class _Scene:
            grid = GRID

        self.scene = _Scene()

    def start_views(self) -> np.ndarray:
        return np.flatnonzero(self.view_bits != self.all_found)

    def found_at(self, view: int, found: int = 0) -> int:
        return found | int(self.view_bits[view])

    def move(self, view: int, action: int) -> int:
        return int(self._next[view, action])


def _one_view(view: int, config: TaskConfig) -> _Task:
    bits = np.zeros(GRID.n_views, dtype=np.int64)
    bits[view] = 1
    return _Task(bits, config)


class _OnlyKeys(Mapping[str, Any]):
    """An info dict that fails the test on any key but the allowed ones."""

    def __init__(self, data: Mapping[str, Any], allowed: set[str]) -> None:
        self._data, self._allowed = dict(data), allowed

    def __getitem__(self, key: str) -> Any:
        if key not in self._allowed:
            raise AssertionError(f'a blind policy read info[{key!r}]')
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)


@pytest.fixture(scope='module')
def dataset(synth_root):
    return load_dataset(synth_root)


def test_the_sweep_finds_the_rule_that_solves_a_row():
    cfg = TaskConfig(variant='mop1', n_targets=1)  # 4 single-step actions
    # The target is seen from every view of row 2 only: "up twice, then along the row".
    bits = np.zeros(GRID.n_views, dtype=np.int64)
    bits[2 * GRID.n_cols : 3 * GRID.n_cols] = 1
    plan = fit_sweep([_Task(bits, cfg)])
    success, _ = plan_outcomes(plan, _Task(bits, cfg))
    assert success.all()
    assert plan.fit_success == 1.0


def test_open_loop_solves_what_it_was_fitted_on_and_beats_the_sweep_there():
    cfg = TaskConfig(variant='map')
    rng = np.random.default_rng(0)
    seen = [_one_view(int(v), cfg) for v in rng.choice(GRID.n_views, 6, replace=False)]
    sweep, loop = fit_sweep(seen), fit_open_loop(seen)
    assert loop.fit_success >= sweep.fit_success
    assert loop.fit_success > 0.9  # 15 actions of up to 4 cells reach 6 views from most starts
    pooled = np.concatenate([plan_outcomes(loop, t)[0] for t in seen])
    assert pooled.mean() == pytest.approx(loop.fit_success)


def test_the_rotated_fit_is_fitted_on_every_turn_of_the_scene():
    cfg = TaskConfig(variant='map')
    seen = [_one_view(3 * GRID.n_cols + 5, cfg)]
    turns = [_one_view(3 * GRID.n_cols + c, cfg) for c in range(GRID.n_cols)]
    rot = fit_open_loop(seen, rotate=True)
    on_turns = np.concatenate([plan_outcomes(rot, t)[0] for t in turns])
    assert on_turns.mean() == pytest.approx(rot.fit_success)
    # The plain fit sees one scene: it solves that one, the rotated fit has to share its 15
    # actions among 18 places.
    plain = fit_open_loop(seen)
    assert plain.fit_success == 1.0 > rot.fit_success


def test_fits_read_the_seen_split_only(dataset):
    cfg = TaskConfig(variant='map')
    seen, unseen = split_tasks(dataset, 'seen', cfg), split_tasks(dataset, 'unseen', cfg)
    report = blind_baselines(dataset, cfg)
    for kind in BLIND_KINDS:
        plan = fit_blind(kind, seen)
        assert plan.as_dict() == fit_blind(kind, seen).as_dict()  # deterministic
        if kind != 'sweep':
            assert plan.sequences.keys() <= {int(v) for t in seen for v in t.start_views()}
        # The reported unseen figure is the seen-only plan's, not a plan that saw unseen.
        exact = np.concatenate([plan_outcomes(plan, t)[0] for t in unseen])
        assert report[kind]['unseen']['sr'] == pytest.approx(exact.mean())
        with_unseen = fit_blind(kind, seen + unseen)
        both = np.concatenate([plan_outcomes(with_unseen, t)[0] for t in unseen])
        assert both.mean() >= exact.mean()  # fitting on the test scenes could only help


def test_blind_policies_never_read_the_observation_or_detections(dataset):
    env = make_aod_env(dataset, split='unseen', variant='map', image_size=32)
    seen = split_tasks(dataset, 'seen', env.config)
    for kind in BLIND_KINDS:
        policy = make_baseline(kind, env, 0, fit_on=seen)
        assert isinstance(policy, BlindPolicy)
        start = int(env.task(env.scene_ids[0]).start_views()[0])
        obs, info = env.reset(options={'scene_id': env.scene_ids[0], 'start_view': start})
        policy.reset(0)
        actions = []
        for _ in range(env.config.max_actions):
            # The observation is poisoned and every info key but the step and view is off-limits.
            a = policy.act(None, _OnlyKeys(info, {'step', 'view_index'}))
            actions.append(a)
            obs, _r, terminated, truncated, info = env.step(a)
            if terminated or truncated:
                break
        assert list(actions) == list(policy.plan.sequence(start)[: len(actions)])


def test_env_evaluation_equals_the_exact_outcomes(dataset):
    for variant in ('map', 'mop1'):
        env = make_aod_env(dataset, split='all', variant=variant, image_size=32)
        seen = split_tasks(dataset, 'seen', env.config)
        for kind in BLIND_KINDS:
            policy = make_baseline(kind, env, 0, fit_on=seen)
            result = evaluate(env, policy)
            exact = [plan_outcomes(policy.plan, env.task(sid)) for sid in env.scene_ids]
            assert [e.success for e in result.episodes] == list(
                np.concatenate([s for s, _ in exact])
            )
            assert [e.path_length for e in result.episodes] == list(
                np.concatenate([n for _, n in exact])
            )


def test_blind_baselines_report(dataset):
    report = blind_baselines(dataset, TaskConfig(variant='map'))
    assert set(report) == {*BLIND_KINDS, 'best'}
    for kind in BLIND_KINDS:
        assert 0.0 <= report[kind]['unseen']['sr'] <= 1.0
        assert report[kind]['seen']['episodes'] > 0
    best = report['best']['unseen']
    assert report[best]['unseen']['sr'] == max(report[k]['unseen']['sr'] for k in BLIND_KINDS)


def test_bad_requests(dataset):
    env = make_aod_env(dataset, split='unseen', variant='map', image_size=32)
    with pytest.raises(ValueError, match='seen scenes'):
        make_baseline('sweep', env, 0)
    with pytest.raises(ValueError, match='unknown blind baseline'):
        fit_blind('telepathy', split_tasks(dataset, 'seen', env.config))
    with pytest.raises(ValueError, match='at least one'):
        fit_sweep([])
    task = SceneTask(dataset.scene(dataset.scene_ids[0]), (1,), TaskConfig(variant='mop1'))
    plan = fit_sweep([split_tasks(dataset, 'seen', env.config)[0]])
    with pytest.raises(ValueError, match='actions'):
        plan_outcomes(plan, task)
