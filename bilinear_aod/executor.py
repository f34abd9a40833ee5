"""Where the training runs of a reproduction execute: here, one after another, or on Ray.

``reproduce ... --executor local`` runs every job (one method x seed) in this process, in
order. ``--executor ray`` makes every job a Ray task with ``--cpus-per-run`` CPUs and
``--gpus-per-run`` GPUs: without ``--address`` on a Ray started here for the purpose, with
one on a running cluster (``ray start --head`` on one machine, ``ray start --address HEAD:6379``
on the others; see ``docs/scale-out.md``).

A job writes its run folder under ``OUT/runs/``. A task that lands on another machine trains
in a folder of its own and sends the folder back, file by file, with its result; a run
folder that holds an interrupted run travels to the worker first, so that either executor
resumes it. A job that fails is reported with its error (a :class:`JobOutcome` with
``error``) and the others go on under both executors.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
import contextlib
from dataclasses import dataclass
import os
from pathlib import Path
import shutil
import socket
import tempfile
import traceback
from typing import Any

from tqdm import tqdm

from bilinear_aod.errors import BilinearAodError

EXECUTORS = ('local', 'ray')
"""What ``--executor`` accepts."""


class ExecutorError(BilinearAodError):
    """An executor that cannot start (Ray missing, a cluster that cannot be reached)."""


@dataclass(frozen=True)
class Job:
    """One training run: ``fn(run_dir, *args)`` returns its result (JSON-ready)."""

    name: str
    """The run's name, also its folder under ``OUT/runs/``."""
    fn: Callable[..., dict[str, Any]]
    """A module-level function (Ray pickles it by reference)."""
    args: tuple[Any, ...]
    """Its arguments after the run folder (picklable)."""


@dataclass(frozen=True)
class JobOutcome:
    """What came back from one job."""

    name: str
    """The job's name."""
    result: dict[str, Any] | None
    """The result; ``None`` when the job failed."""
    error: str | None = None
    """The error (type, message and the last frames of the traceback), when it failed."""
    host: str = ''
    """The machine it ran on."""

    @property
    def ok(self) -> bool:
        """Whether the job succeeded."""
        return self.error is None


@dataclass(frozen=True)
class ExecutorConfig:
    """How to execute jobs."""

    kind: str = 'local'
    """``local`` or ``ray``."""
    address: str | None = None
    """Ray cluster address (``HOST:PORT`` or ``auto``); ``None``: start a Ray here."""
    cpus_per_run: float = 1.0
    """CPUs a Ray task reserves (also its torch threads, rounded down, at least 1)."""
    gpus_per_run: float = 0.0
    """GPUs a Ray task reserves (fractions share a GPU)."""
    local_cpus: int | None = None
    """CPUs of a Ray started here (``None``: all of this machine's)."""

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ValueError(f'executor {self.kind!r}: expected one of {", ".join(EXECUTORS)}')
        if self.cpus_per_run <= 0:
            raise ValueError(f'cpus per run must be positive, got {self.cpus_per_run}')
        if self.gpus_per_run < 0:
            raise ValueError(f'gpus per run must not be negative, got {self.gpus_per_run}')
        if self.kind == 'local' and self.address is not None:
            raise ValueError('--address needs --executor ray')


def _describe(exc: BaseException) -> str:
    frames = traceback.format_exception(type(exc), exc, exc.__traceback__)
    tail = ''.join(frames[-3:]).strip()
    return f'{type(exc).__name__}: {exc}\n{tail}'


def _pack(folder: Path) -> dict[str, bytes]:
    if not folder.is_dir():
        return {}
    files = sorted(p for p in folder.rglob('*') if p.is_file())
    return {str(p.relative_to(folder)): p.read_bytes() for p in files}


def _unpack(files: dict[str, bytes], folder: Path) -> None:
    for rel, data in files.items():
        target = folder / rel
        if folder.resolve() not in target.resolve().parents:
            raise ExecutorError(f'a worker sent {rel!r}, which is outside {folder}')
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + '.part')
        tmp.write_bytes(data)
        os.replace(tmp, target)


def run_local(jobs: Sequence[Job], runs_dir: Path, progress: bool = True) -> list[JobOutcome]:
    """Run the jobs here, in order; a failure is recorded and the next job runs.

    :param jobs: the jobs.
    :param runs_dir: parent of the run folders.
    :param progress: a progress bar.
    :return: one outcome per job, in the jobs' order.
    """
    out = []
    host = socket.gethostname()
    for job in tqdm(jobs, desc='runs', disable=not progress):
        try:
            out.append(JobOutcome(job.name, job.fn(runs_dir / job.name, *job.args), host=host))
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - reported with the job's name, others go on
            out.append(JobOutcome(job.name, None, _describe(exc), host))
    return out


def _ray_task(
    fn: Callable[..., dict[str, Any]],
    run_dir: str,
    args: tuple[Any, ...],
    driver_host: str,
    seed_files: dict[str, bytes] | None,
    threads: int,
) -> tuple[dict[str, Any] | None, str | None, dict[str, bytes] | None, str]:
    """Body of one Ray task (module level so that workers import it)."""
    import torch

    torch.set_num_threads(threads)
    host = socket.gethostname()
    local = host == driver_host and seed_files is None
    folder = Path(run_dir) if local else Path(tempfile.mkdtemp(prefix='aod-run-'))
    try:
        if not local and seed_files:
            _unpack(seed_files, folder)
        try:
            result = fn(folder, *args)
            error = None
        except Exception as exc:  # noqa: BLE001 - reported to the driver
            result, error = None, _describe(exc)
        files = None if local else _pack(folder)
        return result, error, files, host
    finally:
        if not local:
            shutil.rmtree(folder, ignore_errors=True)


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast where nothing listens at ``HOST:PORT`` (Ray itself retries for minutes)."""
    text = address.removeprefix('ray://')
    host, sep, port = text.rpartition(':')
    if not sep or not port.isdigit():
        raise ExecutorError(f'--address {address}: expected HOST:PORT (or auto)')
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise ExecutorError(
            f'cannot start or join {address}: nothing answers there ({exc}); start the head '
            'with: ray start --head'
        ) from None


@contextlib.contextmanager
def _ray_session(cfg: ExecutorConfig) -> Iterator[Any]:
    try:
        import ray
    except ImportError:
        raise ExecutorError(
            'ray is not installed: pip install "ray>=2.9" (or use --executor local)'
        ) from None
    started = not ray.is_initialized()
    if started and cfg.address not in (None, 'auto'):
        _check_reachable(cfg.address)
    if started:
        kwargs: dict[str, Any] = {'include_dashboard': False, 'log_to_driver': False}
        if cfg.address is None:
            kwargs['num_cpus'] = cfg.local_cpus
        try:
            ray.init(address=cfg.address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = cfg.address or 'a local Ray'
            raise ExecutorError(f'cannot start or join {where}: {exc}') from None
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_ray(
    jobs: Sequence[Job], runs_dir: Path, cfg: ExecutorConfig, progress: bool = True
) -> list[JobOutcome]:
    """Run each job as a Ray task; gather results (and run folders from other machines).

    :param jobs: the jobs.
    :param runs_dir: parent of the run folders, on this machine.
    :param cfg: the Ray settings.
    :param progress: a progress bar.
    :return: one outcome per job, in the jobs' order.
    :raises ExecutorError: when Ray is missing or cannot start or join the cluster.
    """
    with _ray_session(cfg) as ray:
        remote = ray.remote(num_cpus=cfg.cpus_per_run, num_gpus=cfg.gpus_per_run)(_ray_task)
        driver_host = socket.gethostname()
        shared = cfg.address is None  # a Ray started here runs on this machine only
        threads = max(1, int(cfg.cpus_per_run))
        refs = {}
        for job in jobs:
            run_dir = runs_dir / job.name
            seed = None if shared else _pack(run_dir)
            refs[job.name] = remote.remote(
                job.fn, str(run_dir), job.args, driver_host, seed, threads
            )
        outcomes: dict[str, JobOutcome] = {}
        pending = {ref: name for name, ref in refs.items()}
        with tqdm(total=len(jobs), desc='runs (ray)', disable=not progress) as bar:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                name = pending.pop(done[0])
                try:
                    result, error, files, host = ray.get(done[0])
                except Exception as exc:  # noqa: BLE001 - a worker died: report, go on
                    outcomes[name] = JobOutcome(name, None, _describe(exc))
                else:
                    if files:
                        _unpack(files, runs_dir / name)
                    outcomes[name] = JobOutcome(name, result, error, host)
                bar.update()
    return [outcomes[job.name] for job in jobs]


def run_jobs(
    jobs: Sequence[Job], runs_dir: Path, cfg: ExecutorConfig | None = None, progress: bool = True
) -> list[JobOutcome]:
    """Run the jobs with the configured executor.

    :param jobs: the jobs (names unique).
    :param runs_dir: parent of the run folders.
    :param cfg: the executor (default: local).
    :param progress: a progress bar.
    :return: one outcome per job, in the jobs' order.
    """
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError(f'job names must be unique, got {names}')
    cfg = cfg or ExecutorConfig()
    runs_dir.mkdir(parents=True, exist_ok=True)
    if cfg.kind == 'local':
        return run_local(jobs, runs_dir, progress)
    return run_ray(jobs, runs_dir, cfg, progress)
