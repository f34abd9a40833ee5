"""``reproduce``: the bootstrap, the convergence criterion, a tiny Fig. 5 and a tiny Table 1 end to
end (MAP and MOP2, three seeds)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bilinear_aod.catalog import BASELINE_NAMES, BLIND_KINDS
from bilinear_aod.cli import main
from bilinear_aod.experiments import BUDGETS, with_budget_overrides
from bilinear_aod.reproduce import _smooth, bootstrap_ci, episodes_to_converge, reproduce_fig5


def test_bootstrap_interval_covers_the_mean_and_shrinks_with_data():
    rng = np.random.default_rng(0)
    small = [rng.random(20) < 0.6 for _ in range(3)]
    large = [rng.random(2000) < 0.6 for _ in range(3)]
    m1, lo1, hi1 = bootstrap_ci(small)
    m2, lo2, hi2 = bootstrap_ci(large)
    assert lo1 <= m1 <= hi1 and lo2 <= m2 <= hi2
    assert hi2 - lo2 < hi1 - lo1
    assert abs(m2 - 0.6) < 0.03
    assert np.isnan(bootstrap_ci([np.array([])])[0])
    constant = bootstrap_ci([np.ones(5), np.ones(7)])
    assert constant == (1.0, 1.0, 1.0)


def _naive_two_level_bootstrap(groups, n_boot, rng):
    stats = []
    for _ in range(n_boot):
        drawn = [groups[i] for i in rng.integers(len(groups), size=len(groups))]
        stats.append(np.mean([g[rng.integers(g.size, size=g.size)].mean() for g in drawn]))
    return np.quantile(stats, 0.025), np.quantile(stats, 0.975)


def test_bootstrap_matches_a_plain_loop_of_the_same_resampling(monkeypatch):
    # groups of different sizes and means, so that both levels of resampling matter
    rng = np.random.default_rng(1)
    groups = [rng.random(n) < p for n, p in ((40, 0.3), (25, 0.6), (60, 0.5))]
    mean, lo, hi = bootstrap_ci(groups, n_boot=4000)
    ref_lo, ref_hi = _naive_two_level_bootstrap(
        [g.astype(float) for g in groups], 4000, np.random.default_rng(2)
    )
    assert mean == pytest.approx(np.mean([g.mean() for g in groups]))
    assert lo == pytest.approx(ref_lo, abs=0.02) and hi == pytest.approx(ref_hi, abs=0.02)
    # drawn in chunks of a few rows: the same distribution
    monkeypatch.setattr('bilinear_aod.reproduce._BOOT_CHUNK', 100)
    _, lo_c, hi_c = bootstrap_ci(groups, n_boot=4000)
    assert lo_c == pytest.approx(lo, abs=0.02) and hi_c == pytest.approx(hi, abs=0.02)


def test_smoothing_uses_partial_windows():
    out = _smooth(np.array([1.0, 0.0, 1.0, 1.0]), 2)
    assert out.tolist() == [1.0, 0.5, 0.5, 1.0]


def test_convergence_is_the_first_episode_after_which_the_running_mean_stays_up():
    scores = np.array([-1.0, -1.0, 1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0, 1.0])
    # windows of 2: means -1, 0, 1, 1, 0, 0, 1, 1, 1 (ending at episodes 2..10)
    assert episodes_to_converge(scores, 0.5, 2) == 8
    assert episodes_to_converge(scores, -0.5, 2) == 3
    assert episodes_to_converge(scores, -5.0, 2) == 2  # the first full window
    assert episodes_to_converge(scores[:6], 0.5, 2) is None  # down again at the end
    assert episodes_to_converge(scores[:1], 0.0, 2) is None  # shorter than a window
    with pytest.raises(ValueError, match='window'):
        episodes_to_converge(scores, 0.0, 0)


def test_tiny_fig5_reports_convergence_per_network(tmp_path):
    budget = with_budget_overrides(
        BUDGETS['small'],
        gridworld_episodes={'gridworld10': 12, 'gridworld20': 2},
        gridworld_max_steps={'gridworld10': 25},
        converge_window=4,
        converge_level=-100.0,  # every full window is above it
    )
    out = tmp_path / 'fig5'
    summary = reproduce_fig5(budget, out, tasks=('gridworld10',), seeds=(0, 1), progress=False)
    assert not summary['failed']
    assert set(summary['runs']) == {
        f'gridworld10-{p}-s{s}' for p in ('linear', 'bilinear') for s in (0, 1)
    }
    config = json.loads((out / 'runs' / 'gridworld10-linear-s0' / 'config.json').read_text())
    assert config['obs_shape'][-1] == budget.observation_size('gridworld10') == 30  # 3 px a cell
    for run in summary['runs'].values():
        assert run['episodes'] == 12 and run['converged_at'] == 4
    rows = {r['policy']: r for r in summary['rows']}
    assert set(rows) == {'linear', 'bilinear'}
    assert rows['linear']['converged'] == 2
    assert rows['linear']['episodes_to_converge'] == (4.0, 4.0, 4.0)
    report = (out / 'report.md').read_text()
    assert '| gridworld10 | bilinear | 2 of 2 |' in report
    assert (out / 'fig5.png').stat().st_size > 0


def test_fig5_of_one_network_reports_the_finished_runs_of_the_other(tmp_path):
    """``--networks linear`` trains only linear; a bilinear run finished earlier in the folder
    (e.g. carried over from another session) is reported beside it, not trained again."""
    out = tmp_path / 'fig5'
    for net, score in (('linear', -1.0), ('bilinear', 1.0)):
        run = out / 'runs' / f'gridworld10-{net}-s0'
        run.mkdir(parents=True)
        rows = ''.join(f'{i},{score},3,1.0\n' for i in range(8))
        (run / 'episodes.csv').write_text(
            'episode,charts/episodic_return,charts/episodic_length,charts/success\n' + rows
        )
        (run / 'done.json').write_text('{"episodes": 8}\n')
    budget = with_budget_overrides(BUDGETS['small'], converge_window=4, converge_level=0.5)
    summary = reproduce_fig5(
        budget, out, tasks=('gridworld10',), policies=('linear',), seeds=(0,), progress=False
    )
    assert set(summary['runs']) == {'gridworld10-linear-s0', 'gridworld10-bilinear-s0'}
    assert summary['runs']['gridworld10-bilinear-s0']['converged_at'] == 4
    assert summary['runs']['gridworld10-linear-s0']['converged_at'] is None
    assert not (out / 'runs' / 'gridworld10-linear-s0' / 'checkpoint.pt').exists()  # not trained
    assert '| gridworld10 | bilinear | 1 of 1 |' in (out / 'report.md').read_text()


@pytest.mark.slow
def test_tiny_table1_end_to_end(tmp_path, monkeypatch):
    # The tiny budget through the CLI, its fresh data set included, with fewer episodes a run
    # and two seeds: what is checked is the table, the report, the plots and the cache, not
    # what is learned.
    tiny = with_budget_overrides(BUDGETS['tiny'], aod_episodes=20, seeds=(0, 1))
    monkeypatch.setitem(BUDGETS, 'tiny', tiny)
    out = tmp_path / 'table1'
    args = [
        'reproduce',
        'table1',
        '--budget',
        'tiny',
        '--out',
        str(out),
        '--variants',
        'map',
        'mop2',
        '--threads',
        '1',  # the tiny networks' convolutions are faster on one thread than on two
    ]
    assert main(args) == 0
    table = json.loads((out / 'table1.json').read_text())
    rows = {(r['variant'], r['policy']): r for r in table['rows']}
    names = ('linear', 'bilinear', *BASELINE_NAMES, 'best blind', 'vision probe')
    assert set(rows) == {(v, p) for v in ('map', 'mop2') for p in names}
    assert rows[('map', 'oracle')]['sr_unseen'][0] == 1.0
    for v in ('map', 'mop2'):
        best = rows[(v, 'best blind')]
        assert best['kind'] in BLIND_KINDS
        assert best['sr_unseen'] == max(rows[(v, k)]['sr_unseen'] for k in BLIND_KINDS)
    assert (out / 'probe' / 'mop1.json').is_file()  # MOP2 shares MOP1's probe, cached
    for row in rows.values():
        for key in ('sr_seen', 'sr_unseen'):
            mean, lo, hi = row[key]
            assert 0.0 <= lo <= mean <= hi <= 1.0
        assert row['seeds'] == (2 if row['policy'] in ('linear', 'bilinear') else 1), row
    runs = sorted(p.name for p in (out / 'runs').iterdir())
    assert len(runs) == 8
    assert table['budget']['aod_episodes'] == 20
    assert all(
        json.loads((out / 'runs' / r / 'result.json').read_text())['episodes'] == 20 for r in runs
    )
    report = (out / 'report.md').read_text()
    assert 'MAP-bilinear' in report and 'MOP2-linear' in report and 'seeds [0, 1]' in report
    assert 'MAP-best blind (' in report and 'MOP2-vision probe' in report
    assert 'changed: aod_episodes=20' in report  # the report states the settings that ran
    assert 'seeds=(0, 1)' in report
    assert (out / 'table1.png').stat().st_size > 10_000
    # A second call reuses every cached run and gives the same table.
    assert main(args) == 0
    again = json.loads((out / 'table1.json').read_text())
    assert again['rows'] == table['rows']
