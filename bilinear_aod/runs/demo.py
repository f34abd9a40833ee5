"""The demo run: the whole graph on a dataset (four processes, or two composed), and its report.

:func:`run_demo` generates the synthetic scenes if they are not there
(:func:`ensure_dataset`), runs :func:`~bilinear_aod.runs.graph_runs.run_graph` with the shipped
bilinear checkpoint (or the behaviour asked for) on one episode from every start view of a
split, and reports SR / APL from the recorded bag beside the oracle's, the random policy's and
the image-blind baselines' (fitted on the seen scenes) from in-process evaluation.
``bilinear-aod demo`` prints that report.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from bilinear_aod.catalog import BASELINE_NAMES
from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import make_baseline
from bilinear_aod.envs.blind import split_tasks
from bilinear_aod.episodes import check_bag, episode_stats, iter_episodes
from bilinear_aod.evaluate import EvalResult, evaluate
from bilinear_aod.interfaces import NAMESPACE
from bilinear_aod.nodes.errors import MissingCheckpointError
from bilinear_aod.nodes.guard import session_of
from bilinear_aod.nodes.policy import SHIPPED_CHECKPOINT
from bilinear_aod.paths import default_data_dir
from bilinear_aod.runs.graph_runs import layout, new_bag_path, run_graph
from bilinear_aod.scenes.dataset import load_dataset
from bilinear_aod.scenes.synth import GENERATOR_VERSION, SynthConfig, generate_dataset

__all__ = ['ensure_dataset', 'run_demo']


def ensure_dataset(path: Path, quiet: bool = False) -> Path:
    """Generate the default synthetic dataset at ``path`` unless one is there.

    :param path: dataset folder.
    :param quiet: no progress output.
    :return: the folder.
    """
    if (path / 'splits.json').is_file():
        try:  # only a hint: a real T-LESS folder has no synth.json, a damaged one is no error
            version = json.loads((path / 'synth.json').read_text()).get('version')
        except (OSError, ValueError, AttributeError):
            version = None
        if version is not None and version != GENERATOR_VERSION and not quiet:
            print(
                f'warning: {path} was made by synthetic generator version {version}; the '
                f'default set, on which the documented results were measured, is version '
                f'{GENERATOR_VERSION} (regenerate with: bilinear-aod scenes synth --out {path})',
                flush=True,
            )
        return path
    if not quiet:
        print(f'no dataset at {path}: generating the synthetic scenes (about 2 minutes)')
    return generate_dataset(path, SynthConfig(), progress=not quiet)


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, flush=True)


def _baselines(data: Path, split: str, episodes: int) -> list[dict[str, Any]]:
    dataset = load_dataset(data)
    env = make_aod_env(dataset, split=split)
    fit_on = split_tasks(dataset, 'seen', env.config) if dataset.splits.get('seen') else None
    out = []
    for name in BASELINE_NAMES:
        if fit_on is None and name not in ('oracle', 'random'):
            continue  # no seen scenes to fit a blind baseline on
        result = evaluate(env, make_baseline(name, env, 0, fit_on), split=split, seed=0)
        if episodes:
            result = EvalResult(result.policy, split, result.variant, result.episodes[:episodes])
        out.append({**result.summary(), 'where': 'in-process'})
    return out


def run_demo(
    *,
    behaviour: str = 'checkpoint',
    checkpoint: Path | None = None,
    data: Path | None = None,
    split: str = 'unseen',
    episodes: int = 0,
    bags: Path = Path('bags'),
    quiet: bool = False,
    namespace: str = NAMESPACE,
    compose: bool = False,
) -> dict[str, Any]:
    """Run the demo and return its report (what ``--json`` prints).

    ``namespace`` puts the whole graph under it (``/robot1``: topics ``/robot1/image``...,
    recorded as such).

    :raises MissingCheckpointError: for a checkpoint run folder that has no checkpoint.
    :raises GraphRunError: for a node that failed.
    :raises KeyboardInterrupt: on Ctrl-C (every process stopped first).
    """
    ckpt = checkpoint or SHIPPED_CHECKPOINT
    if behaviour == 'checkpoint' and not (ckpt / 'checkpoint.pt').is_file() and not ckpt.is_file():
        raise MissingCheckpointError(ckpt)
    root = ensure_dataset(data or default_data_dir(), quiet=quiet)
    bag = new_bag_path(bags, 'demo')
    policy: dict[str, Any] = {
        'behaviour': behaviour,
        'split': split,
        'schedule': 'all_starts',
        'episodes': episodes,
    }
    if behaviour == 'checkpoint':
        policy['checkpoint'] = str(ckpt.resolve())
    run = run_graph(
        bag,
        scenes={'data': str(root.resolve())},
        policy=policy,
        say=lambda text: _say(quiet, text),
        running=f'running {behaviour} on the {split} scenes over {layout(compose)} ...',
        namespace=namespace,
        compose=compose,
    )
    domain, logs, elapsed, own = run.domain, run.logs, run.seconds, run.policy_summary
    sessions: dict[str, list[Any]] = {}
    for ep in iter_episodes(bag, events_only=True, namespace=namespace):
        sessions.setdefault(session_of(ep.episode_id), []).append(ep)
    mine = sessions.pop(str(own.get('session', '')), [])
    stats = episode_stats(mine)
    report = check_bag(bag)
    where = 'graph (bag)' + (f', {own["backend"]}' if own.get('backend') else '')
    graph_rows = [{**s.to_dict(), 'split': split, 'where': where} for s in stats.values()]
    # episodes under another session's id: another graph on the domain, or forged events
    others = [
        {**s.to_dict(), 'session': session}
        for session, eps in sorted(sessions.items())
        for s in episode_stats(eps).values()
    ]
    return {
        'data': str(root),
        'split': split,
        'behaviour': behaviour,
        'checkpoint': str(ckpt) if behaviour == 'checkpoint' else None,
        'domain': domain,
        'namespace': namespace,
        'bag': str(bag),
        'logs': str(logs),
        'bag_ok': report.ok,
        'bag_problems': [str(p) for p in report.errors][:20],
        'recorder': report.recorder.to_dict() if report.recorder is not None else None,
        'incomplete_episodes': list(report.incomplete),
        'undecodable': dict(report.undecodable),
        'seconds': elapsed,
        'discovery_range': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') or 'LOCALHOST',
        'session': own.get('session'),
        'episodes_run': own.get('episodes'),
        'episodes_recorded': len(mine),
        'other_sessions': others,
        'rejected': own.get('rejected', {}),
        'recorder_pauses': own.get('recorder_pauses', 0),
        'graph': graph_rows,
        'policy_summary': {
            k: own.get(k) for k in ('policy', 'backend', 'episodes', 'sr', 'apl', 'latency_s')
        },
        'baselines': _baselines(root, split, episodes),
    }
