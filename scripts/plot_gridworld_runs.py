"""Plot Grid World training runs from their ``episodes.csv``: the 50-episode mean score and
success rate, and epsilon, one line per run (finished or not)::

    .venv/bin/python scripts/plot_gridworld_runs.py OUT.png RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _column(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('out', type=Path)
    parser.add_argument('runs', type=Path, nargs='+')
    parser.add_argument('--window', type=int, default=50)
    args = parser.parse_args()
    fig, (top, mid) = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True)
    eps_ax = mid.twinx()
    for run in args.runs:
        with (run / 'episodes.csv').open() as f:
            rows = list(csv.DictReader(f))
        x = np.arange(1, len(rows) + 1)
        k = np.ones(args.window) / args.window
        score = np.convolve(_column(rows, 'charts/episodic_return'), k, 'valid')
        success = np.convolve(_column(rows, 'charts/success'), k, 'valid')
        xs = x[args.window - 1 :]
        top.plot(xs, score, label=run.name)
        mid.plot(xs, success, label=run.name)
        eps_ax.plot(x, _column(rows, 'charts/epsilon'), color='grey', linestyle=':', lw=0.8)
    top.axhline(0.5, color='grey', linestyle='--', lw=0.8, label='convergence level 0.5')
    top.set_ylabel(f'score ({args.window}-episode mean)')
    top.legend(fontsize=7)
    top.grid(alpha=0.3)
    mid.set_ylabel(f'goal reached ({args.window}-episode rate)')
    mid.set_xlabel('training episode')
    mid.grid(alpha=0.3)
    eps_ax.set_ylabel('epsilon (dotted)', color='grey')
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
