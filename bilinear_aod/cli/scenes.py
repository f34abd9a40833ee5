"""``bilinear-aod scenes synth|info|to-bag``: make, measure, or record a dataset as a scene bag."""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
from typing import Any

from bilinear_aod.cli._common import add_json_arg, emit_json
from bilinear_aod.paths import DEFAULT_DATA_HELP, default_data_dir

__all__ = ['register']

_STAT_LABELS = (
    ('start_views', 'start views', '{:d}'),
    ('unidentified_start_fraction', 'views not identified', '{:.1%}'),
    ('identifiable_fraction', 'views identifying a target', '{:.1%}'),
    ('oracle_success', 'oracle SR (<= 15 actions)', '{:.1%}'),
    ('oracle_actions', 'oracle APL (actions)', '{:.2f}'),
    ('oracle_moves', 'oracle APL (grid moves)', '{:.2f}'),
    ('random_sr', 'random SR (exact)', '{:.1%}'),
    ('random_apl', 'random APL', '{:.2f}'),
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``scenes`` verb.

    :param sub: the top-level subparsers.
    """
    parser = sub.add_parser(
        'scenes',
        help='make a synthetic T-LESS-like dataset, or measure a dataset',
        description='Make a synthetic T-LESS-like dataset in BOP layout, or report the task '
        'statistics of a dataset (synthetic or real T-LESS).',
    )
    scenes = parser.add_subparsers(dest='scenes_verb', metavar='ACTION', required=True)

    synth = scenes.add_parser(
        'synth',
        help='generate the synthetic dataset',
        description='Generate a synthetic T-LESS-like dataset: BOP scene folders with 504 '
        'views each (7 elevations x 72 azimuths), depth, visible masks and annotations, plus '
        'splits.json and targets.json. The same seed gives the same bytes.',
    )
    synth.add_argument(
        '--out', type=Path, default=None, help=f'output folder (default: {DEFAULT_DATA_HELP})'
    )
    synth.add_argument('--scenes', type=int, default=20, help='number of scenes (default 20)')
    synth.add_argument('--seed', type=int, default=0, help='master seed (default 0)')
    synth.add_argument('--size', type=int, default=128, help='image side, pixels (default 128)')
    synth.add_argument(
        '--seen', type=int, default=None, help='scenes in the seen split (default: 3/4)'
    )
    synth.add_argument(
        '--azimuth-step',
        type=float,
        default=5.0,
        choices=(5.0, 10.0, 20.0),
        help='azimuth spacing of the rendered images: 5 as T-LESS (504 per scene, default), '
        '20 for the 126 grid views only',
    )
    synth.add_argument(
        '--version',
        type=int,
        default=2,
        choices=(1, 2),
        help='layout generator: 2 (default) hides the MAP target in a house seen through one '
        'opening, from one view anywhere on the hemisphere; 1 is the first generator, which '
        'image-blind rules solve',
    )
    synth.add_argument(
        '--jobs', type=int, default=None, help='worker processes (default: all CPUs)'
    )
    add_json_arg(synth)
    synth.set_defaults(func=_synth)

    info = scenes.add_parser(
        'info',
        help='per-scene task statistics and contact sheets',
        description='Print per scene the views, objects, targets and the task statistics '
        '(identifiable views, oracle shortest paths, exact random-policy success), pooled per '
        'split, beside the image-blind baselines fitted on the seen split and, with --probe, '
        'the vision probe; and write a PNG contact sheet of the 126 views of each scene. A '
        'set is fit for use where the blind baselines fail and the probe succeeds on unseen '
        'scenes.',
    )
    info.add_argument('data', type=Path, nargs='?', default=None, help='dataset root')
    info.add_argument(
        '--sheets',
        type=Path,
        default=None,
        help='folder for the contact sheets (default: DATA/contact_sheets)',
    )
    info.add_argument('--no-sheets', action='store_true', help='do not draw contact sheets')
    info.add_argument(
        '--variants',
        default='map,mop1',
        help='comma-separated task variants to measure (default map,mop1)',
    )
    info.add_argument(
        '--no-blind',
        action='store_true',
        help='skip the image-blind baselines (fitted on the seen split, scored on each)',
    )
    info.add_argument(
        '--probe',
        action='store_true',
        help='also train the vision probe (behaviour cloning of the oracle from seen-scene '
        'images; a few minutes of CPU per variant) and score it on every split',
    )
    info.add_argument(
        '--probe-size', type=int, default=32, help='image side of the vision probe (default 32)'
    )
    add_json_arg(info)
    info.set_defaults(func=_info)

    to_bag = scenes.add_parser(
        'to-bag',
        help='record every view of some scenes, with their ground truth, as a scene bag',
        description='Write a scene bag (rosbag2 folder, MCAP): for every view of every chosen '
        "scene an /aod/image + /aod/viewpoint pair with one stamp and the view's ground "
        'truth on /aod/ground_truth (split, targets, camera, annotations and visible masks), '
        'so that the viewpoint server, the detector stub and the policy run from the bag '
        'without the dataset folder (node parameter source=bag; bilinear-aod replay).',
    )
    to_bag.add_argument('data', type=Path, nargs='?', default=None, help='dataset root')
    to_bag.add_argument('--out', type=Path, required=True, help='the bag folder to create')
    to_bag.add_argument(
        '--split',
        choices=('all', 'seen', 'unseen'),
        default='all',
        help='scenes of this split (default: all)',
    )
    to_bag.add_argument('--scenes', nargs='+', default=None, help='only these scene ids')
    add_json_arg(to_bag)
    to_bag.set_defaults(func=_to_bag)


def _synth(args: argparse.Namespace) -> int:
    from bilinear_aod.scenes.synth import SynthConfig, generate_dataset

    out = args.out or default_data_dir()
    seen = args.seen if args.seen is not None else round(args.scenes * 0.75)
    cfg = SynthConfig(
        n_scenes=args.scenes,
        seed=args.seed,
        image_size=args.size,
        n_seen=seen,
        azimuth_step_deg=args.azimuth_step,
        version=args.version,
    )
    t0 = time.perf_counter()
    summaries = []
    generate_dataset(out, cfg, jobs=args.jobs, progress=not args.json, on_scene=summaries.append)
    wall = time.perf_counter() - t0
    if args.json:
        emit_json({'out': str(out), 'seconds': wall, 'scenes': summaries})
    else:
        print(f'wrote {cfg.n_scenes} scenes ({seen} seen) to {out} in {wall:.1f} s')
        print(f'next: bilinear-aod scenes info {out}')
    return 0


def _info(args: argparse.Namespace) -> int:
    from bilinear_aod.scenes.dataset import load_dataset
    from bilinear_aod.task_stats import contact_sheet, dataset_stats

    root = args.data or default_data_dir()
    dataset = load_dataset(root)
    variants = [v.strip() for v in args.variants.split(',') if v.strip()]
    stats = dataset_stats(dataset, variants, progress=not args.json)
    extra = _baseline_rows(dataset, variants, args)
    sheets: list[str] = []
    if not args.no_sheets:
        folder = args.sheets or (dataset.root / 'contact_sheets')
        for sid in dataset.scene_ids:
            path = contact_sheet(dataset.scene(sid), dataset.targets(sid), folder / f'{sid}.png')
            sheets.append(str(path))
    if args.json:
        emit_json(
            {'root': str(dataset.root), **stats, 'baselines': extra, 'contact_sheets': sheets}
        )
        return 0
    out = sys.stdout
    out.write(f'{dataset}\n\n')
    out.write('scene   split   views objects                      targets   ')
    out.write(' '.join(f'{v}:ident  {v}:oracle {v}:random' for v in variants) + '\n')
    for sid, s in stats['scenes'].items():  # type: ignore[union-attr]
        objs = ','.join(str(o) for o in s['objects'])
        tg = ','.join(str(t) for t in s['targets'])
        cols = []
        for v in variants:
            st = s[v]
            ident = '/'.join(f'{f:.0%}' for f in st['identifiable_fraction'])
            cols.append(f'{ident:>12} {st["oracle_moves"]:8.2f} {st["random_sr"]:9.1%}')
        out.write(
            f'{sid}  {s["split"] or "-":7} {s["views"]:5d} {objs:28.28} {tg:9} '
            + ' '.join(cols)
            + '\n'
        )
    for split, per_variant in stats['splits'].items():  # type: ignore[union-attr]
        out.write(f'\n{split}:\n')
        header = ''.join(f'{v:>12}' for v in per_variant)
        out.write(f'  {"":30}{header}\n')
        for key, label, fmt in _STAT_LABELS:
            vals = ''.join(f'{fmt.format(per_variant[v][key]):>12}' for v in per_variant)
            out.write(f'  {label:30}{vals}\n')
        for name, label in _baseline_labels(extra):
            vals = ''.join(
                f'{_fmt_sr(extra[v].get(name, {}).get(split)):>12}' for v in per_variant
            )
            out.write(f'  {label:30}{vals}\n')
    if sheets:
        out.write(f'\ncontact sheets: {Path(sheets[0]).parent}/ ({len(sheets)} PNG)\n')
    return 0


def _baseline_rows(
    dataset: Any, variants: list[str], args: argparse.Namespace
) -> dict[str, dict[str, Any]]:
    """Per variant: each blind baseline's and the probe's SR/APL per split."""
    from bilinear_aod.task import TaskConfig

    out: dict[str, dict[str, Any]] = {v: {} for v in variants}
    if not dataset.splits.get('seen'):
        return out  # nothing to fit on
    if not args.no_blind:
        from bilinear_aod.envs.blind import blind_baselines

        for v in variants:
            blind = blind_baselines(dataset, TaskConfig(variant=v), splits=_splits(dataset))
            best = blind.pop('best')
            out[v].update(blind)
            out[v]['best blind'] = {sp: {**blind[k][sp], 'kind': k} for sp, k in best.items()}
    if args.probe:
        from bilinear_aod.probe import ProbeConfig, probe_variant, run_probe

        if not dataset.splits.get('unseen'):
            return out
        for v in variants:
            res = run_probe(
                dataset,
                probe_variant(v),
                ProbeConfig(image_size=args.probe_size),
                progress=not args.json,
            )
            out[v]['vision probe'] = {
                'seen': res.seen.summary(),
                'unseen': res.unseen.summary(),
                'privileged_found_flags': v != 'map',
                'train_seconds': res.train_seconds,
            }
    return out


def _splits(dataset: Any) -> tuple[str, ...]:
    # Not 'all': it holds the seen scenes the blind baselines were fitted on.
    return tuple(sp for sp in ('seen', 'unseen') if dataset.splits.get(sp))


def _baseline_labels(extra: dict[str, dict[str, Any]]) -> list[tuple[str, str]]:
    names: list[str] = []
    for per in extra.values():
        names += [n for n in per if n not in names]
    labels = {'vision probe': 'vision probe SR (MOP: + flags)'}
    return [(n, labels.get(n, f'{n} SR')) for n in names]


def _fmt_sr(entry: dict[str, Any] | None) -> str:
    if not entry:
        return '-'
    return f'{entry["sr"]:.1%}'


def _to_bag(args: argparse.Namespace) -> int:
    from bilinear_aod.cli import CliError
    from bilinear_aod.episodes import check_bag
    from bilinear_aod.episodes.scene_bag import write_scene_bag
    from bilinear_aod.scenes.dataset import load_dataset
    from bilinear_aod.scenes.source import BopSceneSource

    if args.out.exists():
        raise CliError(f'{args.out} exists; choose another --out')
    dataset = load_dataset(args.data or default_data_dir())
    ids = dataset.scene_ids if args.split == 'all' else list(dataset.splits[args.split])
    if args.scenes:
        outside = [s for s in args.scenes if s not in ids]
        if outside:
            raise CliError(f'scenes {outside} are not in split {args.split!r} of {dataset.root}')
        ids = sorted(args.scenes)
    if not ids:
        raise CliError(f'split {args.split!r} of {dataset.root} has no scenes')
    t0 = time.perf_counter()
    views = write_scene_bag(
        BopSceneSource(dataset, ids), args.out, ids, dataset=dataset, progress=not args.json
    )
    wall = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in args.out.iterdir() if f.is_file())
    ok = check_bag(args.out).ok
    if args.json:
        emit_json(
            {
                'out': str(args.out),
                'scenes': ids,
                'views': views,
                'bytes': size,
                'seconds': wall,
                'bag_ok': ok,
            }
        )
    else:
        print(
            f'wrote {views} views of {len(ids)} scenes ({", ".join(ids)}) to {args.out}: '
            f'{size / 2**20:.1f} MiB in {wall:.1f} s{"" if ok else " (check FAILED)"}'
        )
        print(f'next: bilinear-aod replay --bag {args.out} --behaviour oracle')
    return 0
