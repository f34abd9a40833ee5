"""The ``bilinear-aod`` command: one verb per module in this package.

Each verb module exposes ``register(subparsers)``, which adds its parser and sets
``func=handler`` where ``handler(args) -> int`` returns the exit status.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from bilinear_aod import __version__
from bilinear_aod.errors import BilinearAodError

# Verb modules, in the order --help lists them.
_VERB_MODULES: tuple[str, ...] = (
    'demo',
    'scenes',
    'train',
    'train-offline',
    'collect',
    'replay',
    'evaluate',
    'reproduce',
    'bag',
    'node',
    'bench',
)


class CliError(Exception):
    """An error the command reports in one line and exits non-zero with (status 2)."""


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every verb registered.

    :return: the parser.
    """
    parser = argparse.ArgumentParser(
        prog='bilinear-aod',
        description='Active object detection with a bilinear dueling DQN, with or without ROS 2.',
    )
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    parser.add_argument(
        '-v', '--verbose', action='count', default=0, help='more log output (repeat for debug)'
    )
    sub = parser.add_subparsers(dest='verb', metavar='VERB', required=True)
    for name in _VERB_MODULES:
        importlib.import_module(f'bilinear_aod.cli.{name.replace("-", "_")}').register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command.

    :param argv: arguments without the program name (``sys.argv[1:]`` when ``None``).
    :return: the exit status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format='%(levelname)s %(name)s: %(message)s')
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except (CliError, BilinearAodError) as exc:
        print(f'bilinear-aod {args.verb}: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
