"""``bilinear-aod reproduce``: the paper's Table 1 and Fig. 5, with seeds and confidence intervals.

``table1`` trains every method (MAP, MOP1, MOP2 x linear, bilinear) with several seeds on the
seen scenes, evaluates each run greedily from every start view of the seen and unseen scenes,
and reports the mean SR and APL over seeds with 95 % confidence intervals from a two-level
bootstrap (seeds, then episodes within a seed), beside the oracle and the random policy and
the paper's own figures. ``fig5`` trains linear and bilinear on both Grid Worlds and plots the
average score over training, as the paper's Fig. 5.

Runs are cached: a run folder with ``result.json`` is not trained again, so an interrupted
reproduction picks up where it stopped.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
import functools
import json
import os
from pathlib import Path
import platform
import time
from typing import Any

import numpy as np

from bilinear_aod.catalog import BASELINE_NAMES, BLIND_KINDS, GRIDWORLD_TASKS, NETWORKS
from bilinear_aod.executor import ExecutorConfig, Job, run_jobs
from bilinear_aod.experiments import Budget, env_factory, make_env, task_family
from bilinear_aod.scenes.dataset import Dataset, load_dataset

__all__ = [
    'PAPER_TABLE1',
    'bootstrap_ci',
    'episodes_to_converge',
    'reproduce_fig5',
    'reproduce_table1',
]

PAPER_TABLE1: dict[tuple[str, str], tuple[float, float, float, float]] = {
    ('map', 'linear'): (0.962, 3.36, 0.683, 5.69),
    ('map', 'bilinear'): (0.966, 3.29, 0.725, 5.73),
    ('mop1', 'linear'): (0.822, 4.44, 0.624, 9.26),
    ('mop1', 'bilinear'): (0.899, 6.32, 0.786, 8.83),
    ('mop2', 'linear'): (0.819, 4.79, 0.558, 9.08),
    ('mop2', 'bilinear'): (0.861, 5.16, 0.765, 8.62),
}
"""The paper's Table 1 on T-LESS: SR seen, APL seen, SR unseen, APL unseen."""


_BOOT_CHUNK = 4_000_000


def bootstrap_ci(
    groups: Sequence[np.ndarray], n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """Mean over groups (seeds) of each group's mean, with a two-level bootstrap interval.

    Each resample draws the groups with replacement, then the values within each drawn group
    with replacement, and takes the mean of the group means.

    :param groups: one array of per-episode values per seed (may be empty).
    :param n_boot: resamples.
    :param seed: generator seed.
    :param level: coverage of the interval.
    :return: ``(mean, low, high)``; NaN when there are no values.
    """
    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if not groups:
        return (float('nan'),) * 3
    point = float(np.mean([g.mean() for g in groups]))
    rng = np.random.default_rng(seed)
    k = len(groups)
    picks = rng.integers(k, size=(n_boot, k))
    # every draw of group g in every resample at once, in chunks of about 4 M indices
    group_means = np.empty((n_boot, k))
    for g, values in enumerate(groups):
        where = picks == g
        drawn = np.empty(int(where.sum()))
        rows = max(1, _BOOT_CHUNK // values.size)
        for start in range(0, drawn.size, rows):
            n = min(rows, drawn.size - start)
            drawn[start : start + n] = values[
                rng.integers(values.size, size=(n, values.size))
            ].mean(axis=1)
        group_means[where] = drawn
    stats = group_means.mean(axis=1)
    alpha = (1 - level) / 2
    return point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


@dataclass
class _Run:
    variant: str
    policy: str
    seed: int
    result: dict[str, Any]


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no GPU'
    return f'{cpu}, {os.cpu_count()} CPUs, {gpu}, torch {torch.__version__}'


def _scene_subset(dataset: Dataset, split: str, limit: int | None) -> list[str]:
    ids = dataset.splits[split] if split != 'all' else dataset.scene_ids
    return ids[:limit] if limit else ids


def _evaluate_policy(
    make_policy: Callable[[Any], Any], task: str, dataset: Dataset, split: str, budget: Budget
) -> dict[str, Any]:
    """Evaluate ``make_policy(env)`` (the oracle reads the env it is made for)."""
    from bilinear_aod.evaluate import evaluate

    env = make_env(task, dataset, split, budget.image_size)
    policy = make_policy(env)
    res = evaluate(
        env,
        policy,
        split=split,
        scene_ids=_scene_subset(dataset, split, budget.eval_scenes),
        start_stride=budget.eval_stride,
    )
    return {
        **res.summary(),
        'success': [int(e.success) for e in res.episodes],
        'length': [e.path_length for e in res.episodes],
    }


@functools.cache
def _dataset_at(root: str) -> Dataset:
    return load_dataset(root)


def table1_job(
    run_dir: Path,
    variant: str,
    policy: str,
    seed: int,
    data_root: str,
    budget: Budget,
    device: str = 'cpu',
    precision: str = 'fp32',
) -> dict[str, Any]:
    """Train one Table 1 run (``aod-<variant>``, ``policy``, ``seed``) and evaluate it greedily
    on the seen and unseen scenes; a run folder with ``result.json`` is not trained again.

    :param run_dir: the run folder.
    :param variant: ``map``, ``mop1`` or ``mop2``.
    :param policy: ``linear`` or ``bilinear``.
    :param seed: the seed.
    :param data_root: the dataset's folder (on a cluster: the same path on every machine).
    :param budget: the budget.
    :param device: ``--device``.
    :param precision: ``--precision``.
    :return: the result (also written to ``run_dir/result.json``).
    """
    from bilinear_aod.agents.checkpoint import load_policy
    from bilinear_aod.envs.baselines import QPolicy
    from bilinear_aod.train import BEST_DIR, make_greedy_eval, train

    task = f'aod-{variant}'
    result_file = run_dir / 'result.json'
    if result_file.is_file():
        return json.loads(result_file.read_text())
    dataset = _dataset_at(data_root)
    t0 = time.perf_counter()
    net = budget.net_config(task, policy)
    select: dict[str, Any] = {}
    eval_cb = None
    if budget.select_every:
        select = {'eval_every': budget.select_every, 'keep_best': 'eval/success_rate'}
        eval_cb = make_greedy_eval(
            lambda: make_env(task, dataset, 'seen', budget.image_size),
            episodes=budget.select_episodes,
        )
    trained = train(
        env_factory(task, dataset, budget.image_size),
        run_dir,
        task=task,
        dqn=budget.dqn_config(task, seed),
        net=net,
        config=budget.train_config(task, progress=False, tensorboard=False, **select),
        eval_callback=eval_cb,
        resume=(run_dir / 'checkpoint.pt').exists(),
        device=device,
        precision=precision,
    )
    train_s = time.perf_counter() - t0
    best = (run_dir / BEST_DIR / 'checkpoint.pt').is_file()
    chosen = run_dir / BEST_DIR if best else run_dir
    compute = trained.agent.precision
    greedy = QPolicy(load_policy(chosen, device=trained.agent.device, precision=compute), policy)
    result = {
        'variant': variant,
        'policy': policy,
        'seed': seed,
        'train_seconds': train_s,
        'episodes': trained.episodes,
        'evaluated': f'runs/{run_dir.name}/{BEST_DIR}' if best else f'runs/{run_dir.name}',
        'precision': compute,
        'device': str(trained.agent.device),
        'seen': _evaluate_policy(lambda env: greedy, task, dataset, 'seen', budget),
        'unseen': _evaluate_policy(lambda env: greedy, task, dataset, 'unseen', budget),
    }
    result_file.write_text(json.dumps(result) + '\n')
    return result


def _prepare_data(budget: Budget, data: str | Path | None, out: Path) -> Dataset:
    if budget.data_scenes is not None:
        from bilinear_aod.scenes.synth import SynthConfig, generate_dataset

        root = out / 'data'
        if not (root / 'splits.json').is_file():
            n = budget.data_scenes
            cfg = SynthConfig(
                n_scenes=n,
                n_seen=max(1, round(n * 0.75)),
                image_size=budget.data_image_size,
                azimuth_step_deg=20.0,
                seed=11,
            )
            generate_dataset(root, cfg, progress=False)
        return load_dataset(root)
    if data is None:
        from bilinear_aod.paths import default_data_dir

        data = default_data_dir()
    return load_dataset(data)


def _probe(variant: str, dataset: Dataset, budget: Budget, folder: Path) -> dict[str, Any]:
    """The vision probe's per-episode outcomes on seen and unseen scenes, cached in ``folder``
    (MOP2 shares MOP1's: :func:`bilinear_aod.probe.probe_variant`)."""
    from bilinear_aod.probe import ProbeConfig, probe_variant, run_probe

    name = probe_variant(variant)
    cache = folder / f'{name}.json'
    if cache.is_file():
        return json.loads(cache.read_text())
    res = run_probe(
        dataset,
        name,
        ProbeConfig(image_size=budget.image_size, epochs=budget.probe_epochs),
        # scored on the episodes the networks and the baselines are scored on
        scene_ids={s: _scene_subset(dataset, s, budget.eval_scenes) for s in ('seen', 'unseen')},
        start_stride=budget.eval_stride,
    )
    out = {
        split: {
            **r.summary(),
            'success': [int(e.success) for e in r.episodes],
            'length': [e.path_length for e in r.episodes],
        }
        for split, r in (('seen', res.seen), ('unseen', res.unseen))
    }
    out['train_seconds'] = res.train_seconds
    folder.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(out) + '\n')
    return out


def _best_blind(rows: list[dict[str, Any]], variant: str) -> dict[str, Any]:
    """The blind baseline with the highest unseen SR (the strongest naive policy there)."""
    blind = [r for r in rows if r['variant'] == variant and r['policy'] in BLIND_KINDS]
    best = max(blind, key=lambda r: r['sr_unseen'][0])
    return {**best, 'policy': 'best blind', 'kind': best['policy']}


def _fmt_ci(mean: float, lo: float, hi: float, pct: bool) -> str:
    if not np.isfinite(mean):
        return 'n/a'
    if pct:
        return f'{mean:.1%} [{lo:.1%}, {hi:.1%}]'
    return f'{mean:.2f} [{lo:.2f}, {hi:.2f}]'


def reproduce_table1(
    budget: Budget,
    out: str | Path,
    data: str | Path | None = None,
    variants: Sequence[str] = ('map', 'mop1', 'mop2'),
    policies: Sequence[str] = NETWORKS,
    seeds: Sequence[int] | None = None,
    progress: bool = True,
    command: str = '',
    *,
    executor: ExecutorConfig | None = None,
    device: str = 'cpu',
    precision: str = 'fp32',
) -> dict[str, Any]:
    """Train and evaluate every method of Table 1; write ``report.md``, ``table1.json``, PNGs.

    :param budget: compute budget.
    :param out: output folder (``runs/`` inside keeps every run).
    :param data: dataset (ignored when the budget makes its own).
    :param variants: AOD variants.
    :param policies: network kinds.
    :param seeds: seeds (the budget's by default).
    :param progress: progress bars.
    :param command: the command line, recorded in the report.
    :param executor: where the training runs execute (default: here, in order).
    :param device: ``--device`` of every run.
    :param precision: ``--precision`` of every run.
    :return: the aggregated table; ``failed`` lists the runs that failed (name, error), which
        the rows leave out.
    """
    from bilinear_aod.envs.baselines import make_baseline
    from bilinear_aod.envs.blind import BlindPolicy, fit_blind, split_tasks
    from bilinear_aod.task import TaskConfig

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset = _prepare_data(budget, data, out)
    seeds = tuple(seeds) if seeds is not None else budget.seeds
    keys = [(v, p, s) for v in variants for p in policies for s in seeds]
    root = str(Path(dataset.root).resolve())
    jobs = [
        Job(f'{v}-{p}-s{s}', table1_job, (v, p, s, root, budget, device, precision))
        for v, p, s in keys
    ]
    outcomes = run_jobs(jobs, out / 'runs', executor, progress)
    runs = [
        _Run(v, p, s, o.result) for (v, p, s), o in zip(keys, outcomes) if o.result is not None
    ]
    failed = [{'run': o.name, 'error': o.error, 'host': o.host} for o in outcomes if not o.ok]
    baselines: dict[tuple[str, str], dict[str, Any]] = {}
    for v in variants:
        # Blind baselines are fitted once, on the seen scenes, whichever split they are scored on.
        seen_tasks = split_tasks(dataset, 'seen', TaskConfig(variant=v))
        plans = {k: fit_blind(k, seen_tasks) for k in BLIND_KINDS}
        for name in BASELINE_NAMES:
            baselines[(v, name)] = {
                split: _evaluate_policy(
                    lambda env, n=name, plans=plans: (
                        BlindPolicy(plans[n]) if n in plans else make_baseline(n, env, 0)
                    ),
                    f'aod-{v}',
                    dataset,
                    split,
                    budget,
                )
                for split in ('seen', 'unseen')
            }
        baselines[(v, 'vision probe')] = _probe(v, dataset, budget, out / 'probe')
    rows: list[dict[str, Any]] = []
    for v in variants:
        for p in (*policies, *BASELINE_NAMES, 'vision probe'):
            row: dict[str, Any] = {'variant': v, 'policy': p}
            for split in ('seen', 'unseen'):
                if p in policies:
                    per_seed = [r.result[split] for r in runs if r.variant == v and r.policy == p]
                    if not per_seed:
                        continue
                else:
                    per_seed = [baselines[(v, p)][split]]
                succ = [np.array(e['success']) for e in per_seed]
                lens = [np.array(e['length'])[np.array(e['success'], bool)] for e in per_seed]
                row[f'sr_{split}'] = bootstrap_ci(succ)
                row[f'apl_{split}'] = bootstrap_ci(lens)
                row[f'episodes_{split}'] = int(sum(len(s) for s in succ))
            if 'sr_seen' not in row:  # every seed of this method failed
                continue
            row['seeds'] = (
                sum(r.variant == v and r.policy == p for r in runs) if p in policies else 1
            )
            rows.append(row)
        rows.append(_best_blind(rows, v))
    wall = time.perf_counter() - t0
    table = {
        'budget': budget.to_dict(),
        'data': str(dataset.root),
        'seeds': list(seeds),
        'rows': rows,
        'wall_seconds': wall,
        'train_seconds': sum(r.result['train_seconds'] for r in runs),
        'failed': failed,
        'executor': (executor or ExecutorConfig()).kind,
        'compute': _compute_summary([r.result for r in runs]),
        'machine': _machine(),
        'command': command,
        'date': time.strftime('%Y-%m-%d'),
    }
    (out / 'table1.json').write_text(json.dumps(table, indent=1) + '\n')
    _plot_table1(rows, variants, policies, out / 'table1.png')
    _plot_training(runs, variants, policies, out / 'training_curves.png')
    (out / 'report.md').write_text(_table1_markdown(table, variants, policies))
    return table


def fig5_job(
    run_dir: Path,
    task: str,
    policy: str,
    seed: int,
    budget: Budget,
    device: str = 'cpu',
    precision: str = 'fp32',
) -> dict[str, Any]:
    """Train one Fig. 5 run; a run folder with ``done.json`` is not trained again, one with
    only a checkpoint resumes.

    :param run_dir: the run folder.
    :param task: ``gridworld10`` or ``gridworld20``.
    :param policy: ``linear`` or ``bilinear``.
    :param seed: the seed.
    :param budget: the budget.
    :param device: ``--device``.
    :param precision: ``--precision``.
    :return: ``{'episodes': N}``.
    """
    from bilinear_aod.train import train

    done = run_dir / 'done.json'
    if done.is_file():
        return json.loads(done.read_text())
    trained = train(
        env_factory(task, None, budget.observation_size(task), **budget.env_options(task)),
        run_dir,
        task=task,
        dqn=budget.dqn_config(task, seed),
        net=budget.net_config(task, policy),
        # the replay buffer goes with every checkpoint, so that a resume continues exactly
        config=budget.train_config(task, progress=False, tensorboard=False, save_replay=True),
        resume=(run_dir / 'checkpoint.pt').exists(),
        device=device,
        precision=precision,
    )
    result = {'episodes': trained.episodes}
    done.write_text(json.dumps(result) + '\n')
    return result


def _failed_lines(failed: Sequence[dict[str, Any]]) -> list[str]:
    if not failed:
        return []
    lines = [
        f'**{len(failed)} run(s) failed** and are left out of the table (rerun the same command '
        'to retry them; finished runs are kept):',
        '',
    ]
    for f in failed:
        first = (f['error'] or '').splitlines()[0]
        where = f' on {f["host"]}' if f.get('host') else ''
        lines.append(f'- `{f["run"]}`{where}: {first}')
    return [*lines, '']


def _compute_summary(results: Sequence[dict[str, Any]]) -> str:
    seen = sorted({(r.get('device', 'cpu'), r.get('precision', 'fp32')) for r in results})
    return '; '.join(f'{d}, {p}' for d, p in seen) or 'none'


def _table1_markdown(
    table: dict[str, Any], variants: Sequence[str], policies: Sequence[str]
) -> str:
    b = table['budget']
    lines = [
        '# Table 1 reproduced: linear vs bilinear dueling DQN on active object detection',
        '',
        f'- command: `{table["command"]}`',
        f'- budget: **{b["name"]}** ({b["notes"]})',
        f'- data: `{table["data"]}`; seeds {table["seeds"]}; every start view of the '
        + ('evaluated scenes' if b['eval_scenes'] else 'seen and unseen scenes')
        + (f' (every {b["eval_stride"]}th start view)' if b['eval_stride'] > 1 else ''),
        f'- machine: {table["machine"]}; runs on {table.get("compute", "cpu, fp32")}, '
        f'executor {table.get("executor", "local")}',
        f'- date: {table["date"]}; wall time {table["wall_seconds"] / 60:.1f} min '
        f'(training {table["train_seconds"] / 60:.1f} min)',
        '',
        *_failed_lines(table.get('failed', [])),
        'Mean over seeds, 95 % bootstrap interval in brackets (seeds, then episodes). APL is '
        'over successful episodes. Paper: the figures of its Table 1 on T-LESS, for reference '
        '(a different dataset).',
        '',
        'Beside the networks: the oracle (shortest paths, knows every detection: the upper '
        'bound), the uniform random policy, the image-blind baselines fitted on the seen '
        'scenes (sweep, open-loop, open-loop-rot: they know the start view and the step '
        'count, never the image; *best blind* is the one with the highest unseen SR) and the '
        'vision probe (behaviour cloning of the oracle from seen-scene images; for MOP it '
        "also gets the found flags, a privileged input, and MOP2 shares MOP1's probe). A "
        'network result means something where it stands above the best blind baseline.',
        '',
        '| method | SR seen | APL seen | SR unseen | APL unseen | paper SR seen / unseen |',
        '|---|---|---|---|---|---|',
    ]
    for row in table['rows']:
        name = f'{row["variant"].upper()}-{row["policy"]}'
        if row['policy'] == 'best blind':
            name += f' ({row["kind"]})'
        paper = PAPER_TABLE1.get((row['variant'], row['policy']))
        ref = f'{paper[0]:.1%} / {paper[2]:.1%}' if paper else ''
        lines.append(
            f'| {name} | {_fmt_ci(*row["sr_seen"], True)} | {_fmt_ci(*row["apl_seen"], False)} '
            f'| {_fmt_ci(*row["sr_unseen"], True)} | {_fmt_ci(*row["apl_unseen"], False)} '
            f'| {ref} |'
        )
    lines += [
        '',
        '![SR with 95 % intervals](table1.png)',
        '',
        '![training](training_curves.png)',
        '',
    ]
    return '\n'.join(lines)


def _plot_table1(
    rows: list[dict[str, Any]], variants: Sequence[str], policies: Sequence[str], path: Path
) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = [*policies, 'oracle', 'random', 'best blind', 'vision probe']
    colors = {
        'linear': '#4c72b0',
        'bilinear': '#dd8452',
        'oracle': '#55a868',
        'random': '#8c8c8c',
        'best blind': '#c44e52',
        'vision probe': '#8172b3',
    }
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.1), sharey=True)
    width = 0.8 / len(names)
    for ax, split in zip(axes, ('seen', 'unseen')):
        for j, name in enumerate(names):
            xs, ys, err = [], [], [[], []]
            for i, v in enumerate(variants):
                row = next(r for r in rows if r['variant'] == v and r['policy'] == name)
                m, lo, hi = row[f'sr_{split}']
                xs.append(i + (j - (len(names) - 1) / 2) * width)
                ys.append(m)
                err[0].append(m - lo)
                err[1].append(hi - m)
            ax.bar(xs, ys, width, yerr=err, capsize=3, color=colors.get(name), label=name)
        ax.set_xticks(range(len(variants)))
        ax.set_xticklabels([v.upper() for v in variants])
        ax.set_title(f'{split} scenes')
        ax.set_ylim(0, 1.05)
        ax.grid(axis='y', alpha=0.3)
    axes[0].set_ylabel('success rate')
    handles, labels = axes[1].get_legend_handles_labels()  # below the bars, never over them
    fig.legend(handles, labels, loc='lower center', ncol=len(names), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every point (fewer at the start)."""
    if values.size == 0:
        return values
    csum = np.concatenate([[0.0], np.cumsum(values, dtype=float)])
    idx = np.arange(1, values.size + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def _episode_column(run_dir: Path, column: str) -> np.ndarray:
    import csv

    path = run_dir / 'episodes.csv'
    if not path.is_file():
        return np.empty(0)
    with path.open() as fh:
        return np.array([float(r[column]) for r in csv.DictReader(fh)])


def _plot_training(
    runs: list[_Run], variants: Sequence[str], policies: Sequence[str], path: Path
) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(variants), figsize=(4.2 * len(variants), 3.3), squeeze=False)
    colors = {'linear': '#4c72b0', 'bilinear': '#dd8452'}
    for ax, v in zip(axes[0], variants):
        for p in policies:
            curves = []
            for r in runs:
                if r.variant == v and r.policy == p:
                    run_dir = path.parent / 'runs' / f'{v}-{p}-s{r.seed}'
                    curves.append(_smooth(_episode_column(run_dir, 'charts/success'), 100))
            if not curves:
                continue
            n = min(len(c) for c in curves)
            arr = np.stack([c[:n] for c in curves])
            x = np.arange(1, n + 1)
            ax.plot(x, arr.mean(0), color=colors.get(p), label=p)
            ax.fill_between(x, arr.min(0), arr.max(0), color=colors.get(p), alpha=0.2)
        ax.set_title(f'{v.upper()}: training success (100-episode mean)', fontsize=9)
        ax.set_xlabel('episode')
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel('success rate')
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def episodes_to_converge(scores: np.ndarray, level: float, window: int) -> int | None:
    """When a training run converged: the first episode after which the mean score of the last
    ``window`` episodes never falls below ``level`` again.

    :param scores: the score of every training episode, in order.
    :param level: the convergence level.
    :param window: episodes of the running mean (only full windows count).
    :return: the episode number (1-based: the last episode of the first window that stays at
        or above the level); ``None`` when the run never converged, or is shorter than a window.
    :raises ValueError: for a window below 1.
    """
    if window < 1:
        raise ValueError(f'window must be at least 1, got {window}')
    scores = np.asarray(scores, dtype=float)
    if scores.size < window:
        return None
    csum = np.concatenate([[0.0], np.cumsum(scores)])
    running = (csum[window:] - csum[:-window]) / window  # running[i]: episodes i+1 .. i+window
    below = np.flatnonzero(running < level)
    if below.size == 0:
        return window
    if below[-1] == running.size - 1:
        return None
    return int(below[-1]) + 1 + window


def _fig5_rows(
    runs: dict[str, dict[str, Any]], tasks: Sequence[str], policies: Sequence[str]
) -> list[dict[str, Any]]:
    """One row per task and network: convergence over the seeds, with intervals."""
    rows = []
    for t in tasks:
        for p in policies:
            mine = [r for r in runs.values() if r['task'] == t and r['policy'] == p]
            if not mine:
                continue
            # a run that did not converge counts as its length: a lower bound
            censored = [
                r['converged_at'] if r['converged_at'] is not None else r['episodes'] for r in mine
            ]
            finals = [r['last_10pct_score'] for r in mine if r['last_10pct_score'] is not None]
            rows.append(
                {
                    'task': t,
                    'policy': p,
                    'seeds': len(mine),
                    'converged': sum(r['converged_at'] is not None for r in mine),
                    'episodes_to_converge': bootstrap_ci([np.array([c]) for c in censored]),
                    'per_seed': [r['converged_at'] for r in mine],
                    'final_score': bootstrap_ci([np.array([f]) for f in finals]),
                }
            )
    return rows


def reproduce_fig5(
    budget: Budget,
    out: str | Path,
    tasks: Sequence[str] = ('gridworld10', 'gridworld20'),
    policies: Sequence[str] = NETWORKS,
    seeds: Sequence[int] | None = None,
    progress: bool = True,
    command: str = '',
    *,
    executor: ExecutorConfig | None = None,
    device: str = 'cpu',
    precision: str = 'fp32',
) -> dict[str, Any]:
    """Train linear and bilinear on the Grid Worlds and plot the average score over training.

    :param budget: compute budget.
    :param out: output folder.
    :param tasks: Grid World tasks.
    :param policies: network kinds.
    :param seeds: seeds (the budget's by default).
    :param progress: progress bars.
    :param command: the command line, recorded in the report.
    :param executor: where the training runs execute (default: here, in order).
    :param device: ``--device`` of every run.
    :param precision: ``--precision`` of every run.
    :return: a summary; ``failed`` lists the runs that failed.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    seeds = tuple(seeds) if seeds is not None else budget.seeds
    summary: dict[str, Any] = {'runs': {}}
    for t in tasks:
        if task_family(t) != 'gridworld':
            raise ValueError(f'fig5 trains Grid World tasks, not {t!r}')
    keys = [(t, p, s) for t in tasks for p in policies for s in seeds]
    jobs = [
        Job(f'{t}-{p}-s{s}', fig5_job, (t, p, s, budget, device, precision)) for t, p, s in keys
    ]
    outcomes = run_jobs(jobs, out / 'runs', executor, progress)
    summary['failed'] = [
        {'run': o.name, 'error': o.error, 'host': o.host} for o in outcomes if not o.ok
    ]
    done = {o.name for o in outcomes if o.ok}
    # runs of other Grid Worlds or networks finished earlier in this folder are reported too
    done |= {
        f'{t}-{p}-s{s}'
        for t in GRIDWORLD_TASKS
        for p in NETWORKS
        for s in seeds
        if (out / 'runs' / f'{t}-{p}-s{s}' / 'done.json').is_file()
    }
    tasks = [t for t in GRIDWORLD_TASKS if t in tasks or any(n.startswith(f'{t}-') for n in done)]
    policies = [p for p in NETWORKS if p in policies or any(f'-{p}-s' in n for n in done)]
    window, level = budget.converge_window, budget.converge_level
    for t, p, s in [(t, p, s) for t in tasks for p in policies for s in seeds]:
        name = f'{t}-{p}-s{s}'
        if name not in done:
            continue
        ret = _episode_column(out / 'runs' / name, 'charts/episodic_return')
        summary['runs'][name] = {
            'task': t,
            'policy': p,
            'seed': s,
            'episodes': int(ret.size),
            'last_10pct_score': float(ret[-max(1, ret.size // 10) :].mean()) if ret.size else None,
            'converged_at': episodes_to_converge(ret, level, window),
        }
    summary['convergence'] = {'level': level, 'window': window}
    summary['rows'] = _fig5_rows(summary['runs'], tasks, policies)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 3.6), squeeze=False)
    colors = {'linear': '#4c72b0', 'bilinear': '#dd8452'}
    for ax, t in zip(axes[0], tasks):
        for p in policies:
            curves = [
                _smooth(
                    _episode_column(out / 'runs' / f'{t}-{p}-s{s}', 'charts/episodic_return'),
                    window,
                )
                for s in seeds
                if f'{t}-{p}-s{s}' in summary['runs']
            ]
            curves = [c for c in curves if c.size]
            if not curves:
                continue
            n = min(c.size for c in curves)
            arr = np.stack([c[:n] for c in curves])
            x = np.arange(1, n + 1)
            ax.plot(x, arr.mean(0), color=colors.get(p), label=p)
            ax.fill_between(x, arr.min(0), arr.max(0), color=colors.get(p), alpha=0.2)
        ax.axhline(level, color='grey', linestyle='--', linewidth=0.8, label=f'level {level:g}')
        size = t.removeprefix('gridworld')
        ax.set_title(
            f'Grid World {size} x {size}: score ({window}-episode mean; band: min-max of seeds)',
            fontsize=9,
        )
        ax.set_xlabel('training episode')
        ax.set_ylabel('score')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'fig5.png', dpi=110)
    plt.close(fig)
    summary.update(
        {
            'budget': budget.to_dict(),
            'seeds': list(seeds),
            'wall_seconds': time.perf_counter() - t0,
            'machine': _machine(),
            'command': command,
            'executor': (executor or ExecutorConfig()).kind,
        }
    )
    (out / 'fig5.json').write_text(json.dumps(summary, indent=1) + '\n')
    lines = [
        '# Fig. 5 reproduced: average score over training on Grid World, linear vs bilinear',
        '',
        f'- command: `{command}`',
        f'- budget: **{budget.name}** ({budget.notes}); seeds {list(seeds)}',
        f'- machine: {summary["machine"]}; wall time {summary["wall_seconds"] / 60:.1f} min; '
        f'executor {summary["executor"]}',
        '',
        *_failed_lines(summary['failed']),
        f'A run has **converged** at the first episode after which the mean score of the last '
        f'{window} episodes stays at or above {level:g} to the end of the run. A run that never '
        'did counts as its length in the mean (so a mean with unconverged seeds is a lower '
        'bound, marked >=). Intervals: 95 % bootstrap over the seeds.',
        '',
        '| task | network | converged | episodes to converge, mean [95 %] | per seed | '
        'score, last 10 % [95 %] |',
        '|---|---|---:|---|---|---|',
    ]
    for row in summary['rows']:
        mark = '' if row['converged'] == row['seeds'] else '>= '
        etc = row['episodes_to_converge']
        fin = row['final_score']
        per_seed = ', '.join('-' if c is None else str(c) for c in row['per_seed'])
        lines.append(
            f'| {row["task"]} | {row["policy"]} | {row["converged"]} of {row["seeds"]} | '
            f'{mark}{etc[0]:.0f} [{etc[1]:.0f}, {etc[2]:.0f}] | {per_seed} | '
            f'{fin[0]:.3f} [{fin[1]:.3f}, {fin[2]:.3f}] |'
        )
    lines += [
        '',
        '| run | episodes | converged at | score, last 10 % of episodes |',
        '|---|---:|---:|---:|',
    ]
    for name, r in summary['runs'].items():
        score = r['last_10pct_score']
        at = '-' if r['converged_at'] is None else str(r['converged_at'])
        lines.append(
            f'| {name} | {r["episodes"]} | {at} | {score:.3f} |'
            if score is not None
            else f'| {name} | 0 | - | n/a |'
        )
    lines += ['', '![Fig. 5](fig5.png)', '']
    (out / 'report.md').write_text('\n'.join(lines))
    return summary
