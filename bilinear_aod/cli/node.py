"""``bilinear-aod node <kind> [<kind> ...]``: run nodes of the graph over Cyclone DDS,
without ROS: one node, or several in one process with intra-process delivery (a component
container, :class:`~bilinear_aod.graph.runner.ComponentContainer`).

``python -m bilinear_aod.cli.node <kind> ...`` is the same command without the other verbs
(what :class:`~bilinear_aod.graph.launch.GraphLauncher` runs: it starts faster).
"""

from __future__ import annotations

import argparse
import logging
import sys

from bilinear_aod.cli._common import add_json_arg, emit_json
from bilinear_aod.interfaces import NAMESPACE

__all__ = ['main', 'register']

_KINDS = ('viewpoint-server', 'policy', 'detector', 'recorder')


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``node`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'node',
        help='run a node of the graph (viewpoint-server, policy, detector, recorder), or '
        'several in one process',
        description='Run one node of the active-perception graph as a ROS 2 compatible '
        'participant over Cyclone DDS (no ROS install needed): a ros2 machine on the same '
        'ROS_DOMAIN_ID sees its topics. Parameters come from a ROS 2 parameter file '
        "(/**/<node name>: ros__parameters: ..., keys matched against the node's full name "
        'as rclcpp does) and --param overrides. Several kinds run in one process, as an '
        'rclcpp component container runs them: one DDS participant announcing every node, '
        'and what one node publishes handed to the others as the object itself (written to '
        'DDS too when a reader outside the process is matched). Stops on Ctrl-C / SIGTERM.',
    )
    p.add_argument(
        'kind', nargs='+', choices=_KINDS, help='which node; several: one process for all'
    )
    p.add_argument(
        '--param',
        '-p',
        action='append',
        default=[],
        metavar='KEY=VALUE',
        help='set a parameter (repeatable); values are YAML-typed as with ros2 run -p; with '
        'several kinds it applies to each node that has the parameter',
    )
    p.add_argument(
        '--params-file', default=None, help='ROS 2 parameter file (the config/*.yaml layout)'
    )
    p.add_argument('--domain', type=int, default=None, help='DDS domain (default ROS_DOMAIN_ID)')
    p.add_argument('--namespace', default=NAMESPACE, help=f'topic namespace (default {NAMESPACE})')
    p.add_argument(
        '--name',
        action='append',
        default=[],
        metavar='[KIND=]NAME',
        help="node name (default: the ROS package's); KIND=NAME names one of several kinds "
        '(repeatable)',
    )
    p.add_argument(
        '--list-params',
        action='store_true',
        help='print the parameters with their defaults and descriptions, and exit',
    )
    add_json_arg(p)
    p.set_defaults(func=_run)


def _names(kinds: list[str], given: list[str]) -> dict[str, str]:
    """Each kind's node name from the ``--name`` items."""
    from bilinear_aod.cli import CliError
    from bilinear_aod.graph.runner import node_class

    names = {k: node_class(k).NAME for k in kinds}
    for item in given:
        kind, sep, name = item.rpartition('=')
        if not sep:
            if len(kinds) > 1:
                raise CliError(f'--name {item}: with several kinds, say which: --name KIND=NAME')
            kind = kinds[0]
        if kind not in names:
            raise CliError(f'--name {item}: {kind!r} is not among the kinds given ({kinds})')
        names[kind] = name
    if len(set(names.values())) < len(names):
        raise CliError(f'two nodes of one name: {names}; give them --name KIND=NAME')
    return names


def _assignments(kinds: list[str], items: list[str]) -> dict[str, list[str]]:
    """The ``--param`` items each kind takes: with one kind all of them, with several those
    naming a parameter the kind has (a parameter no kind has is an error)."""
    from bilinear_aod.graph.runner import node_class
    from bilinear_aod.nodes.errors import ParamError
    from bilinear_aod.nodes.params import param_specs

    if len(kinds) == 1:
        return {kinds[0]: list(items)}
    known = {k: {s.name for s in param_specs(node_class(k).PARAMS)} for k in kinds}
    out: dict[str, list[str]] = {k: [] for k in kinds}
    for item in items:
        key = item.split('=', 1)[0].strip()
        takers = [k for k in kinds if key in known[k]]
        if not takers:
            raise ParamError(
                ', '.join(kinds), f'unknown parameter {key!r}: none of {", ".join(kinds)} has it'
            )
        for k in takers:
            out[k].append(item)
    return out


class _NodeFormatter(logging.Formatter):
    """``[<node name>] LEVEL: text``, the node name being the logger's last part."""

    def format(self, record: logging.LogRecord) -> str:
        record.node = record.name.rsplit('.', 1)[-1]
        return super().format(record)


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.cli import CliError
    from bilinear_aod.graph.runner import node_class, node_params, run_container
    from bilinear_aod.nodes.params import param_specs

    kinds: list[str] = list(args.kind)
    if len(set(kinds)) < len(kinds):
        raise CliError(f'a kind given twice: {kinds}; one process runs one node of each kind')
    names = _names(kinds, args.name)
    if args.list_params:
        listing = [
            {
                'node': names[k],
                'parameters': [
                    {
                        'name': s.name,
                        'type': s.type.__name__,
                        'default': s.default,
                        'description': s.description,
                    }
                    for s in param_specs(node_class(k).PARAMS)
                ],
            }
            for k in kinds
        ]
        if args.json:
            emit_json(listing[0] if len(listing) == 1 else listing)
        else:
            for entry in listing:
                if len(listing) > 1:
                    print(f'{entry["node"]}:')
                for s in entry['parameters']:
                    print(
                        f'{s["name"]} ({s["type"]}, default {s["default"]!r}): {s["description"]}'
                    )
        return 0
    assignments = _assignments(kinds, args.param)
    nodes = [
        (
            k,
            node_params(
                node_class(k),
                params_file=args.params_file,
                assignments=assignments[k],
                node_name=names[k],
                namespace=args.namespace,
            ),
            names[k],
        )
        for k in kinds
    ]
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_NodeFormatter('[%(node)s] %(levelname)s: %(message)s'))
    node_log = logging.getLogger('bilinear_aod.node')
    node_log.addHandler(handler)
    node_log.setLevel(logging.DEBUG if args.verbose > 1 else logging.INFO)
    node_log.propagate = False
    return run_container(nodes, namespace=args.namespace, domain_id=args.domain)


def main(argv: list[str] | None = None) -> int:
    """``bilinear-aod node`` on its own.

    :param argv: the arguments after ``node``.
    :return: the exit status.
    """
    from bilinear_aod.cli import CliError
    from bilinear_aod.errors import BilinearAodError

    parser = argparse.ArgumentParser(prog='bilinear-aod node')
    parser.add_argument('-v', '--verbose', action='count', default=0)
    register(parser.add_subparsers(dest='verb', required=True))
    args = parser.parse_args(['node', *(sys.argv[1:] if argv is None else argv)])
    logging.basicConfig(level=logging.WARNING, format='%(levelname)s %(name)s: %(message)s')
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (CliError, BilinearAodError) as exc:
        print(f'bilinear-aod node: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
