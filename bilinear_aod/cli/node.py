"""``bilinear-aod node <kind>``: run one node of the graph over Cyclone DDS, without ROS.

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
        help='run one node of the graph (viewpoint-server, policy, detector, recorder)',
        description='Run one node of the active-perception graph as a ROS 2 compatible '
        'participant over Cyclone DDS (no ROS install needed): a ros2 machine on the same '
        'ROS_DOMAIN_ID sees its topics. Parameters come from a ROS 2 parameter file '
        "(/**/<node name>: ros__parameters: ..., keys matched against the node's full name "
        'as rclcpp does) and --param overrides. Stops on Ctrl-C / '
        'SIGTERM.',
    )
    p.add_argument('kind', choices=_KINDS, help='which node')
    p.add_argument(
        '--param',
        '-p',
        action='append',
        default=[],
        metavar='KEY=VALUE',
        help='set a parameter (repeatable); values are YAML-typed as with ros2 run -p',
    )
    p.add_argument(
        '--params-file', default=None, help='ROS 2 parameter file (the config/*.yaml layout)'
    )
    p.add_argument('--domain', type=int, default=None, help='DDS domain (default ROS_DOMAIN_ID)')
    p.add_argument('--namespace', default=NAMESPACE, help=f'topic namespace (default {NAMESPACE})')
    p.add_argument('--name', default=None, help="node name (default: the ROS package's)")
    p.add_argument(
        '--list-params',
        action='store_true',
        help='print the parameters with their defaults and descriptions, and exit',
    )
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.graph.runner import node_class, node_params, run_node
    from bilinear_aod.nodes.params import param_specs

    cls = node_class(args.kind)
    name = args.name or cls.NAME
    if args.list_params:
        specs = param_specs(cls.PARAMS)
        if args.json:
            emit_json(
                {
                    'node': name,
                    'parameters': [
                        {
                            'name': s.name,
                            'type': s.type.__name__,
                            'default': s.default,
                            'description': s.description,
                        }
                        for s in specs
                    ],
                }
            )
        else:
            for s in specs:
                print(f'{s.name} ({s.type.__name__}, default {s.default!r}): {s.description}')
        return 0
    params = node_params(
        cls,
        params_file=args.params_file,
        assignments=args.param,
        node_name=name,
        namespace=args.namespace,
    )
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f'[{name}] %(levelname)s: %(message)s'))
    node_log = logging.getLogger('bilinear_aod.node')
    node_log.addHandler(handler)
    node_log.setLevel(logging.DEBUG if args.verbose > 1 else logging.INFO)
    node_log.propagate = False
    return run_node(
        args.kind, params, node_name=name, namespace=args.namespace, domain_id=args.domain
    )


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
