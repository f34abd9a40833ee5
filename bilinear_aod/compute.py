"""Where the networks run and in which precision: ``--device`` and ``--precision``.

``--device auto`` is the first CUDA device where PyTorch sees one, else the CPU. ``--precision
auto`` is bf16 where the hardware multiplies bf16 matrices natively (a CUDA device that
supports bf16; a CPU with AMX tiles, or AVX512-BF16 where a short measurement shows it faster
than fp32) and fp32 elsewhere. bf16 is *mixed* precision: the convolutions and matrix products
run under :func:`torch.autocast`, while the weights, the loss, the TD targets and the optimizer
state stay fp32. ``fp32`` (the default) leaves every number as it was.

The choice is made once per run, at run time, from what the machine reports, and recorded in
the run's config (``extra.compute``) and log, so a run on another CPU family says what it did.
"""

from __future__ import annotations

import contextlib
from dataclasses import asdict, dataclass
import functools
from pathlib import Path
import time
from typing import Any

import torch

from .errors import BilinearAodError

DEVICE_CHOICES = ('auto', 'cpu', 'cuda', 'cuda:N')
"""What ``--device`` accepts (``cuda:N``: the N-th CUDA device)."""
PRECISIONS = ('fp32', 'bf16', 'auto')
"""What ``--precision`` accepts."""

_CPUINFO = Path('/proc/cpuinfo')


class ComputeError(BilinearAodError):
    """A device or precision that this machine cannot provide."""


class DeviceUnavailableError(ComputeError):
    """A CUDA device was asked for where there is none (or not that many)."""

    def __init__(self, spec: str, count: int) -> None:
        self.spec = spec
        self.count = count
        have = 'no CUDA device' if count == 0 else f'{count} CUDA device(s) (cuda:0..{count - 1})'
        super().__init__(
            f'--device {spec}: this machine has {have} visible to PyTorch '
            f'(torch {torch.__version__}, CUDA build {torch.version.cuda or "none"}); '
            'use --device cpu or auto'
        )


class PrecisionUnavailableError(ComputeError):
    """bf16 was asked for on a device that cannot run it."""


def resolve_device(spec: str | torch.device | None = 'auto') -> torch.device:
    """The device a ``--device`` value names.

    :param spec: ``auto`` (or ``None``), ``cpu``, ``cuda``, ``cuda:N``, or a device.
    :return: the device.
    :raises DeviceUnavailableError: for CUDA where PyTorch sees none, or an index past the
        last device.
    :raises ValueError: for anything else (``mps``, ``gpu``, ``cuda:x``...).
    """
    if isinstance(spec, torch.device):
        spec = str(spec)
    text = 'auto' if spec is None else str(spec).strip().lower()
    if text == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    if text == 'cpu':
        return torch.device('cpu')
    if text == 'cuda' or text.startswith('cuda:'):
        index_text = text.partition(':')[2]
        if index_text and not index_text.isdigit():
            raise ValueError(f'--device {spec}: the CUDA index must be a number (cuda:0)')
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(index_text) if index_text else 0
        if index >= count:
            raise DeviceUnavailableError(str(spec), count)
        return torch.device('cuda', index)
    raise ValueError(f'--device {spec}: expected one of {", ".join(DEVICE_CHOICES)}')


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as Linux reports them (empty elsewhere)."""
    try:
        text = _CPUINFO.read_text(errors='replace')
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith(('flags', 'Features')):
            return frozenset(line.partition(':')[2].split())
    return frozenset()


def cpu_model() -> str:
    """The CPU's model name (``unknown`` where Linux does not say)."""
    try:
        text = _CPUINFO.read_text(errors='replace')
    except OSError:
        return 'unknown'
    for line in text.splitlines():
        if line.startswith('model name'):
            return line.partition(':')[2].strip()
    return 'unknown'


@functools.cache
def _bf16_matmul_speedup(n: int = 512, repeats: int = 5) -> float:
    """fp32 over bf16 time of an ``n x n`` matrix product on this CPU (median of ``repeats``)."""
    a = torch.randn(n, n)
    b = torch.randn(n, n)
    times: dict[torch.dtype, float] = {}
    for dtype in (torch.float32, torch.bfloat16):
        x, y = a.to(dtype), b.to(dtype)
        x @ y  # warm-up: kernel selection
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            x @ y
            runs.append(time.perf_counter() - t0)
        times[dtype] = sorted(runs)[len(runs) // 2]
    return times[torch.float32] / max(times[torch.bfloat16], 1e-9)


@dataclass(frozen=True)
class Compute:
    """A resolved device and precision, with the reason for the choice."""

    device: str
    """The torch device, e.g. ``cpu`` or ``cuda:0``."""
    precision: str
    """``fp32`` or ``bf16``."""
    requested: str
    """The ``--precision`` value asked for (``auto`` records what it chose in :attr:`reason`)."""
    reason: str
    """Why this precision, in a sentence (for the log)."""
    hardware: str
    """The CPU model or the CUDA device's name."""

    @property
    def torch_device(self) -> torch.device:
        """:attr:`device` as a :class:`torch.device`."""
        return torch.device(self.device)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (recorded in a run's config as ``extra.compute``)."""
        return asdict(self)

    def describe(self) -> str:
        """One line for the log."""
        return f'device {self.device} ({self.hardware}), precision {self.precision}: {self.reason}'


def _cpu_bf16_choice() -> tuple[bool, str]:
    flags = cpu_flags()
    if 'amx_bf16' in flags:
        return True, 'the CPU has AMX bf16 tiles'
    if 'avx512_bf16' in flags:
        speedup = _bf16_matmul_speedup()
        if speedup > 1.1:
            return True, f'the CPU has AVX512-BF16, measured {speedup:.1f}x fp32 here'
        return False, f'the CPU has AVX512-BF16 but measured only {speedup:.2f}x fp32 here'
    return False, 'the CPU reports no bf16 matrix units (AMX or AVX512-BF16)'


def resolve_compute(
    device: str | torch.device | None = 'auto', precision: str = 'fp32'
) -> Compute:
    """Resolve ``--device`` and ``--precision`` for this machine.

    :param device: see :func:`resolve_device`.
    :param precision: ``fp32``, ``bf16`` or ``auto``.
    :return: the choice.
    :raises DeviceUnavailableError: see :func:`resolve_device`.
    :raises PrecisionUnavailableError: for ``bf16`` on a CUDA device without bf16 support.
    :raises ValueError: for an unknown precision.
    """
    if precision not in PRECISIONS:
        raise ValueError(f'--precision {precision}: expected one of {", ".join(PRECISIONS)}')
    dev = resolve_device(device)
    if dev.type == 'cuda':
        hardware = torch.cuda.get_device_name(dev)
        native = torch.cuda.is_bf16_supported()
        why_native = 'the GPU supports bf16' if native else 'the GPU has no bf16 support'
    else:
        hardware = cpu_model()
        native, why_native = _cpu_bf16_choice() if precision == 'auto' else (True, '')
    if precision == 'fp32':
        chosen, reason = 'fp32', 'asked for'
    elif precision == 'bf16':
        if dev.type == 'cuda' and not native:
            raise PrecisionUnavailableError(
                f'--precision bf16: {hardware} ({dev}) does not support bf16; use fp32 or auto'
            )
        chosen = 'bf16'
        emulated = dev.type == 'cpu' and not ({'amx_bf16', 'avx512_bf16'} & cpu_flags())
        slow = ' (no bf16 matrix units on this CPU: expect it slower)' if emulated else ''
        reason = 'asked for' + slow
    else:
        chosen = 'bf16' if native else 'fp32'
        reason = f'auto: {why_native}'
    return Compute(str(dev), chosen, precision, reason, hardware)


def autocast(
    compute: Compute | str, device: torch.device | str = 'cpu'
) -> contextlib.AbstractContextManager[Any]:
    """The context that runs forward passes in ``compute``'s precision.

    :param compute: a :class:`Compute`, or a precision name (then ``device`` says where).
    :param device: the device, when ``compute`` is a name.
    :return: :func:`torch.autocast` to bf16, or a context that changes nothing for fp32.
    """
    if isinstance(compute, Compute):
        precision, dev = compute.precision, compute.torch_device
    else:
        precision, dev = compute, torch.device(device)
    if precision == 'fp32':
        return contextlib.nullcontext()
    if precision != 'bf16':
        raise ValueError(f'precision {precision!r}: expected fp32 or bf16')
    return torch.autocast(dev.type, dtype=torch.bfloat16)
