"""Fast batch-1 Q-values for a trained network: ONNX Runtime, with plain PyTorch as the fallback.

A greedy policy computes ``Q(s, .)`` for one observation per decision. On a CPU, eager
PyTorch spends a good part of that in per-operator dispatch and in its batch-1 max pooling;
ONNX Runtime runs the same graph (exported once, weights frozen) with prepacked convolution
kernels, about twice as fast on the development machine (``bench/``, row "decision
latency"). :func:`make_q_function` picks the backend:

- ``'auto'`` (``load_policy(run, backend='auto')``, for deployed policies): ONNX Runtime
  when the package is installed and the network runs on the CPU, checked against eager
  PyTorch on probe observations; eager PyTorch when the package is missing, and also if
  export, loading or the check fails (then with a warning saying why);
- ``'onnxruntime'``: ONNX Runtime or an :class:`InferenceBackendError`;
- ``'eager'``: the network itself under ``torch.inference_mode``.

Exporting is cheap, but its first call in a process imports the exporter, about a second. The
exported models are therefore kept in a cache folder (:func:`onnx_cache_dir`), one file per
network and weights (a SHA-256 of the structure, the weights, the torch version and the export
settings); a cached model is checked against eager PyTorch like a fresh one, and one that fails
to load or to agree is exported again.

Every backend maps ``uint8`` ``[B, C, H, W]`` observations to ``float32`` ``[B, n_actions]``
Q-values. An ONNX Runtime function holds a copy of the weights taken when it was built: use it
for a trained, fixed network, never for one that is still learning.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import functools
import hashlib
from importlib.util import find_spec
import io
import logging
import os
from pathlib import Path
import tempfile
from typing import Literal, Protocol, get_args
import warnings

import numpy as np
import torch

from bilinear_aod.compute import autocast
from bilinear_aod.errors import BilinearAodError
from bilinear_aod.nets import DuelingQNet

__all__ = [
    'Backend',
    'EagerQFunction',
    'InferenceBackendError',
    'ONNX_CACHE_ENV',
    'OnnxQFunction',
    'QFunction',
    'make_q_function',
    'onnx_cache_dir',
    'probe_observations',
]

ONNX_CACHE_ENV = 'BILINEAR_AOD_ONNX_CACHE'
"""Environment variable naming the folder of exported ONNX models; ``off`` (or empty): export
every time, cache nothing."""
_OPSET = 17
_EXPORT_VERSION = 1
"""Part of a cached model's key: raise it when :func:`_export_onnx` changes what it writes."""
_log = logging.getLogger(__name__)

Backend = Literal['auto', 'onnxruntime', 'eager']
"""Where Q-values are computed (see the module docstring)."""

CHECK_RTOL = 1e-3
"""Tolerance of the Q-values of a fast backend against eager PyTorch, relative to the largest
|Q| of the same observation (another CPU's SIMD width and summation order move float32
Q-values by ~1e-4 of their scale; a wrong graph moves them by far more)."""
CHECK_ATOL = 1e-5
"""Absolute floor of the same tolerance (for networks whose Q-values are all near 0)."""


class InferenceBackendError(BilinearAodError):
    """A requested inference backend cannot run this network here.

    :param backend: the backend.
    :param reason: what went wrong.
    """

    def __init__(self, backend: str, reason: str) -> None:
        self.backend = backend
        self.reason = reason
        super().__init__(
            f'inference backend {backend!r} is unavailable: {reason}; install it '
            "(pip install onnxruntime) or use backend='eager'"
        )


class QFunction(Protocol):
    """Q-values of a batch of observations."""

    backend: str
    """The backend that computes them (``'onnxruntime'`` or ``'eager'``)."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Q-values.

        :param obs: ``uint8`` ``[B, C, H, W]``.
        :return: ``float32`` ``[B, n_actions]``.
        """
        ...


class EagerQFunction:
    """The network itself: shares its weights (sees later updates).

    :param net: the Q-network (its train/eval mode is left as it is).
    :param device: where it runs.
    :param precision: ``fp32``, or ``bf16`` to run the forward pass under bf16 autocast
        (:mod:`bilinear_aod.compute`); the Q-values come back as ``float32`` either way.
    """

    backend = 'eager'

    def __init__(
        self, net: DuelingQNet, device: str | torch.device = 'cpu', precision: str = 'fp32'
    ) -> None:
        self.device = torch.device(device)
        self.net = net
        self.precision = precision

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Q-values.

        :param obs: ``uint8`` ``[B, C, H, W]``.
        :return: ``float32`` ``[B, n_actions]``.
        """
        x = torch.from_numpy(np.ascontiguousarray(obs)).to(self.device)
        with torch.inference_mode(), autocast(self.precision, self.device):
            return self.net(x).float().cpu().numpy()


class OnnxQFunction:
    """The network exported to ONNX and run by ONNX Runtime on the CPU (weights copied).

    :param net: the Q-network; exported in eval mode (it has no dropout or batch norm).
    :param threads: intra-op threads of the session; ``None``: ``torch.get_num_threads()``, so
        that a node limited to one torch thread stays on one.
    :param model: the network already exported to ONNX (``None``: export it now).
    :raises InferenceBackendError: if ``onnxruntime`` is missing or export or loading fails.
    """

    backend = 'onnxruntime'

    def __init__(
        self, net: DuelingQNet, threads: int | None = None, model: bytes | None = None
    ) -> None:
        try:
            import onnxruntime as ort
        except ImportError as exc:
            raise InferenceBackendError(
                self.backend, f'cannot import onnxruntime ({exc})'
            ) from exc
        self.threads = int(threads) if threads is not None else torch.get_num_threads()
        if self.threads < 1:
            raise ValueError(f'threads must be positive, got {self.threads}')
        if model is None:
            model = _export_onnx(net)
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # worker threads sleep between decisions instead of spinning: an idle graph stays idle
        options.add_session_config_entry('session.intra_op.allow_spinning', '0')
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                model, options, providers=['CPUExecutionProvider']
            )
        except Exception as exc:  # onnxruntime raises its own types, all mean "cannot load"
            raise InferenceBackendError(self.backend, f'{type(exc).__name__}: {exc}') from exc
        self._input = self._session.get_inputs()[0].name
        self.obs_shape = net.obs_shape
        self.n_actions = net.n_actions

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Q-values.

        :param obs: ``uint8`` ``[B, C, H, W]``.
        :return: ``float32`` ``[B, n_actions]``.
        """
        (q,) = self._session.run(None, {self._input: np.ascontiguousarray(obs)})
        return q


def _export_onnx(net: DuelingQNet) -> bytes:
    """The network as ONNX bytes, batch dimension dynamic, ``uint8`` input."""
    probe = torch.zeros(1, *net.obs_shape, dtype=torch.uint8)
    buffer = io.BytesIO()
    was_training = net.training
    net.eval()
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # the TorchScript exporter warns that it is deprecated and that shape checks are
            # traced as constants; the result is checked numerically against eager instead
            warnings.simplefilter('ignore')
            torch.onnx.export(
                net,
                (probe,),
                buffer,
                dynamo=False,
                input_names=['obs'],
                output_names=['q'],
                dynamic_axes={'obs': {0: 'batch'}, 'q': {0: 'batch'}},
                opset_version=_OPSET,
            )
    except Exception as exc:  # the exporter raises many types; all mean "no ONNX model"
        raise InferenceBackendError('onnxruntime', f'export failed: {exc!r}'[:500]) from exc
    finally:
        net.train(was_training)
    return buffer.getvalue()


def onnx_cache_dir() -> Path | None:
    """The folder of exported ONNX models: ``$BILINEAR_AOD_ONNX_CACHE`` when set (``off`` or
    empty: none), else ``~/.cache/bilinear_aod/onnx``.

    :return: the folder (it may not exist yet), or ``None`` for no cache.
    """
    value = os.environ.get(ONNX_CACHE_ENV)
    if value is None:
        return Path.home() / '.cache' / 'bilinear_aod' / 'onnx'
    if value.strip().lower() in ('', 'off'):
        return None
    return Path(value)


@functools.cache
def _code_digest() -> bytes:
    """A digest of the code an export depends on: the network modules and this one."""
    import bilinear_aod.nets as nets

    digest = hashlib.sha256()
    for path in sorted(Path(nets.__file__).parent.glob('*.py')) + [Path(__file__)]:
        digest.update(path.read_bytes())
    return digest.digest()


def _model_key(net: DuelingQNet) -> str:
    """What a cached export is named by: the network's class, configuration, structure and
    weights, and what the export depends on (its code, torch's version, the settings)."""
    from bilinear_aod import __version__

    head = (
        f'{_EXPORT_VERSION}/{__version__}/{torch.__version__}/{_OPSET}/'
        f'{type(net).__module__}.{type(net).__qualname__}/{getattr(net, "config", None)!r}/'
        f'{net.obs_shape}/{net!r}'
    )
    digest = hashlib.sha256(head.encode())
    digest.update(_code_digest())
    for name, tensor in net.state_dict().items():
        flat = tensor.detach().cpu().contiguous().reshape(-1)
        digest.update(f'{name}/{flat.dtype}/{tuple(tensor.shape)}'.encode())
        digest.update(flat.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _onnx_model(net: DuelingQNet, *, read: bool = True) -> tuple[bytes, Path | None]:
    """The network as ONNX bytes, from the cache or exported now (and then cached).

    :param net: the network.
    :param read: take a cached model if there is one (else export, and replace it).
    :return: the bytes, and the cache file they were read from (``None`` when exported).
    """
    folder = onnx_cache_dir()
    path = None if folder is None else folder / f'{_model_key(net)}.onnx'
    if path is not None and read:
        with contextlib.suppress(OSError):
            return path.read_bytes(), path
    model = _export_onnx(net)
    if path is not None:
        _store(path, model)
    return model, None


def _store(path: Path, model: bytes) -> None:
    """Write a cache entry whole or not at all, whoever else writes the same one."""
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.stem}.', suffix='.tmp')
        with os.fdopen(fd, 'wb') as f:
            f.write(model)
        os.replace(tmp, path)
    except OSError as exc:  # a cache that cannot be written costs the export, nothing else
        _log.debug('cannot cache the exported model in %s: %s', path.parent, exc)
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _checked_onnx(net: DuelingQNet, eager: EagerQFunction, threads: int | None) -> OnnxQFunction:
    """An ONNX Runtime function that agrees with eager PyTorch; a cached model that does not
    load or agree is exported again, once."""
    model, cached = _onnx_model(net)
    try:
        return _agreeing(OnnxQFunction(net, threads, model), eager)
    except InferenceBackendError:
        if cached is None:
            raise
        _log.info('the cached ONNX model %s does not serve; exporting again', cached)
    model, _ = _onnx_model(net, read=False)
    return _agreeing(OnnxQFunction(net, threads, model), eager)


def _agreeing(fast: OnnxQFunction, eager: EagerQFunction) -> OnnxQFunction:
    try:
        problem = _agrees(fast, eager)
    except Exception as exc:  # ONNX Runtime raises its own types: the model does not run
        raise InferenceBackendError('onnxruntime', f'{type(exc).__name__}: {exc}'[:500]) from exc
    if problem:
        raise InferenceBackendError('onnxruntime', problem)
    return fast


def probe_observations(obs_shape: tuple[int, ...], n: int = 8, seed: int = 0) -> np.ndarray:
    """Observations a fast backend is checked on: seeded noise, black and white images.

    :param obs_shape: ``(C, H, W)``.
    :param n: how many (at least 2).
    :param seed: seed of the noise.
    :return: ``uint8`` ``[n, C, H, W]``.
    """
    obs = np.random.default_rng(seed).integers(0, 256, (n, *obs_shape), dtype=np.uint8)
    obs[0] = 0
    obs[1] = 255
    return obs


def _agrees(fast: Callable[[np.ndarray], np.ndarray], eager: EagerQFunction) -> str:
    """Empty if ``fast`` matches ``eager`` on the probes (batch 1 and batched), else why not."""
    obs = probe_observations(eager.net.obs_shape)
    want = eager(obs)
    got = np.concatenate([fast(obs[i : i + 1]) for i in range(len(obs))] + [fast(obs)])
    want = np.concatenate([want, want])
    if got.shape != want.shape or got.dtype != np.float32:
        return f'Q-values of shape {got.shape} {got.dtype}, expected {want.shape} float32'
    scale = CHECK_RTOL * np.abs(want).max(axis=1, keepdims=True) + CHECK_ATOL
    diff = np.abs(got - want)
    if (diff > scale).any():
        return (
            f'Q-values differ from eager PyTorch by up to {diff.max():.3g} (tolerance: '
            f"{CHECK_RTOL:g} of each observation's largest |Q|, + {CHECK_ATOL:g})"
        )
    # What the policy does must not change: the same greedy action wherever eager's best
    # action leads the runner-up by more than the tolerance (closer than that is a tie).
    top2 = np.sort(want, axis=1)[:, -2:]
    clear = (top2[:, 1] - top2[:, 0]) > 2 * scale[:, 0]
    differ = clear & (got.argmax(axis=1) != want.argmax(axis=1))
    if differ.any():
        return f'the greedy action differs from eager PyTorch on {int(differ.sum())} probes'
    return ''


def make_q_function(
    net: DuelingQNet,
    backend: Backend = 'auto',
    device: str | torch.device = 'cpu',
    threads: int | None = None,
    precision: str = 'fp32',
) -> QFunction:
    """The fastest working Q-value function for a trained network.

    :param net: the Q-network, trained (a fast backend copies its weights now).
    :param backend: ``'auto'``, ``'onnxruntime'`` or ``'eager'`` (see the module docstring).
    :param device: where eager PyTorch runs; ONNX Runtime is used on the CPU only.
    :param threads: threads of a fast backend (``None``: ``torch.get_num_threads()``).
    :param precision: ``fp32``, or ``bf16`` (eager PyTorch under bf16 autocast; ONNX Runtime
        runs fp32, so ``'auto'`` then means eager).
    :return: a :class:`QFunction`.
    :raises ValueError: for an unknown backend.
    :raises InferenceBackendError: for ``'onnxruntime'`` when it is missing, fails, runs on
        another device or disagrees with eager PyTorch.
    """
    if backend not in get_args(Backend):
        raise ValueError(f"backend must be 'auto', 'onnxruntime' or 'eager', got {backend!r}")
    eager = EagerQFunction(net, device, precision)
    if backend == 'eager' or (backend == 'auto' and find_spec('onnxruntime') is None):
        return eager
    if precision != 'fp32':
        if backend == 'onnxruntime':
            raise InferenceBackendError('onnxruntime', f'ONNX Runtime runs fp32, not {precision}')
        return eager  # without the optional package there is nothing to warn about
    try:
        if eager.device.type != 'cpu':
            raise InferenceBackendError(
                'onnxruntime', f'the network runs on {eager.device}, ONNX Runtime on the CPU'
            )
        fast = _checked_onnx(net, eager, threads)
    except InferenceBackendError as exc:
        if backend == 'onnxruntime':
            raise
        warnings.warn(f'{exc.reason}: using eager PyTorch', stacklevel=2)
        return eager
    return fast
