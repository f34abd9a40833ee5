"""Helpers shared by the verb modules."""

from __future__ import annotations

import argparse
from collections.abc import Callable
import json
import math
from pathlib import Path
import signal
import sys
from typing import Any, TypeVar

from bilinear_aod.paths import DEFAULT_DATA_HELP

__all__ = [
    'SIGTERM_STATUS',
    'add_data_arg',
    'add_json_arg',
    'emit_json',
    'jsonable',
    'until_sigterm',
]

T = TypeVar('T')

SIGTERM_STATUS = 128 + signal.SIGTERM
"""Exit status of a verb stopped by SIGTERM (the shell's convention)."""


def add_data_arg(parser: argparse.ArgumentParser) -> None:
    """Add ``--data DIR`` with the project's default dataset folder.

    :param parser: the verb's parser.
    """
    parser.add_argument(
        '--data',
        type=Path,
        default=None,
        help=f'dataset root (BOP / T-LESS layout); default: {DEFAULT_DATA_HELP}',
    )


def add_json_arg(parser: argparse.ArgumentParser) -> None:
    """Add ``--json`` (machine-readable output on stdout).

    :param parser: the verb's parser.
    """
    parser.add_argument('--json', action='store_true', help='print machine-readable JSON only')


def jsonable(value: Any) -> Any:
    """Turn NaN into ``None`` and tuples into lists, recursively, for strict JSON.

    :param value: any JSON-like value.
    :return: the cleaned value.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, 'item') and callable(value.item):  # numpy scalars
        return jsonable(value.item())
    return value


def emit_json(value: Any) -> None:
    """Print a value as indented strict JSON on stdout.

    :param value: the value.
    """
    json.dump(jsonable(value), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write('\n')


class _TerminatedError(Exception):
    """SIGTERM arrived."""


def until_sigterm(job: Callable[[], T]) -> T | None:
    """Run a graph job so that SIGTERM unwinds it like Ctrl-C (its nodes are stopped).

    :param job: the job.
    :return: its result, or ``None`` after SIGTERM (with a line on stderr saying so).
    """

    def terminate(signum: int, frame: Any) -> None:
        raise _TerminatedError

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        return job()
    except _TerminatedError:
        print('terminated: every node was stopped', file=sys.stderr)
        return None
    finally:
        signal.signal(signal.SIGTERM, previous)


def _device_arg(text: str) -> str:
    value = text.strip().lower()
    head, _, index = value.partition(':')
    if value in ('auto', 'cpu', 'cuda') or (head == 'cuda' and index.isdigit()):
        return value
    raise argparse.ArgumentTypeError(f'{text!r}: expected auto, cpu, cuda or cuda:N')


def add_compute_args(parser: argparse.ArgumentParser, default_device: str = 'auto') -> None:
    """Add ``--device`` and ``--precision`` (see :mod:`bilinear_aod.compute`).

    :param parser: the verb's parser.
    :param default_device: the default of ``--device``.
    """
    parser.add_argument(
        '--device',
        type=_device_arg,
        default=default_device,
        help=f'where the networks run: auto (CUDA if PyTorch sees one, else the CPU), cpu, '
        f'cuda, cuda:N ({default_device}); CUDA where there is none is an error',
    )
    parser.add_argument(
        '--precision',
        choices=('fp32', 'bf16', 'auto'),
        default='fp32',
        help="fp32 (the default, the paper's); bf16: forward passes under bf16 autocast, "
        'weights, loss and optimizer in fp32; auto: bf16 where the GPU or CPU has bf16 matrix '
        'units (AMX, or AVX512-BF16 where it measures faster), else fp32',
    )


def _namespace_arg(text: str) -> str:
    from bilinear_aod.interfaces import ROS_NAME

    stripped = text.strip()
    value = stripped.rstrip('/') or '/'
    if not stripped.startswith('/') or (value != '/' and not ROS_NAME.fullmatch(value)):
        raise argparse.ArgumentTypeError(
            f'{text!r}: expected an absolute ROS namespace such as /aod or /robot1/aod '
            '(each part [A-Za-z_][A-Za-z0-9_]*)'
        )
    return value


def add_namespace_arg(parser: argparse.ArgumentParser) -> None:
    """Add ``--namespace`` (the namespace the whole graph runs in).

    :param parser: the verb's parser.
    """
    from bilinear_aod.interfaces import NAMESPACE

    parser.add_argument(
        '--namespace',
        type=_namespace_arg,
        default=NAMESPACE,
        help=f'run the four nodes and their topics under this namespace ({NAMESPACE}); the bag '
        'records the topics as named there, e.g. /robot1/image',
    )


def add_compose_arg(parser: argparse.ArgumentParser) -> None:
    """Add ``--compose`` (the server, detector and policy in one process).

    :param parser: the verb's parser.
    """
    parser.add_argument(
        '--compose',
        action='store_true',
        help='run the viewpoint server, the detector and the policy in one process with '
        'intra-process delivery, as an rclcpp component container does (the recorder in its '
        'own, over DDS): the same episodes and bag, more episodes a second; default: a '
        'process per node',
    )
