"""Launch the graph's nodes as separate processes, without ROS (the runner's ``ros2 launch``).

:class:`GraphLauncher` starts ``bilinear-aod node <kind>`` processes on one DDS domain, each
with its parameters in a ROS 2 parameter file and its log in a file, and stops them in the
order given (SIGINT, then SIGKILL after a grace period). Children run in their own process
group, so a Ctrl-C in the terminal reaches only the launcher, which then stops them in order
(the policy first, so that it can close its episode; the recorder last, so that it records
that); on Linux they also get SIGTERM from the kernel if the launcher dies
(``PR_SET_PDEATHSIG``), so no node outlives it. :func:`free_domain` finds a DDS domain that
nobody on this host uses.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time
from types import TracebackType
from typing import IO, Any

import yaml

from bilinear_aod.graph.runner import node_class, stop_rank
from bilinear_aod.interfaces import NAMESPACE

__all__ = [
    'HEARTBEAT_CONFIG',
    'GraphLauncher',
    'NodeProcess',
    'free_domain',
    'graph_running',
    'process_children',
]

_PR_SET_PDEATHSIG = 1

HEARTBEAT_CONFIG = (
    '<CycloneDDS><Domain><Internal>'
    '<HeartbeatInterval minsched="5ms">20ms</HeartbeatInterval>'
    '</Internal></Domain></CycloneDDS>'
)
"""Cyclone configuration the launcher gives its children: a heartbeat interval of 20 ms instead
of Cyclone's 100 ms. A writer learns that a reader holds its samples only from the
acknowledgement that answers a heartbeat, and while samples are unacknowledged Cyclone sends a
heartbeat about once an interval; the policy's recorder confirmations wait for that round
(0.14-0.20 s with the default, about 0.03 s with this, measured at the end of a replay).
Heartbeats go out only while something is unacknowledged, so an idle graph sends no more of
them. A ``CYCLONEDDS_URI`` of the caller's is read after this one and wins."""


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: the launcher's own cleanup has to do
        pass


@dataclass
class NodeProcess:
    """One node process."""

    kind: str
    """``viewpoint-server``, ``policy``, ``detector`` or ``recorder``."""
    name: str
    """Its node name."""
    proc: subprocess.Popen[bytes]
    """The process."""
    log_path: Path
    """Its stderr (the node's log)."""
    params_path: Path
    """The parameter file it was started with."""

    @property
    def pid(self) -> int:
        """Its process id."""
        return self.proc.pid

    def alive(self) -> bool:
        """Whether it is still running."""
        return self.proc.poll() is None

    def log(self) -> str:
        """What it has logged so far."""
        try:
            return self.log_path.read_text(encoding='utf-8', errors='replace')
        except FileNotFoundError:
            return ''


class GraphLauncher:
    """Starts and stops node processes on one domain; a context manager that stops them all.

    :param domain_id: the DDS domain.
    :param log_dir: folder for the parameter files and logs (created).
    :param namespace: the graph's namespace.
    :param env: extra environment variables for the children.
    """

    def __init__(
        self,
        domain_id: int,
        log_dir: str | os.PathLike[str],
        *,
        namespace: str = NAMESPACE,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.domain_id = domain_id
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.namespace = namespace
        self.env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id), **(env or {})}
        self.env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        uri = self.env.get('CYCLONEDDS_URI', '').strip()
        self.env['CYCLONEDDS_URI'] = f'{HEARTBEAT_CONFIG},{uri}' if uri else HEARTBEAT_CONFIG
        self.nodes: dict[str, NodeProcess] = {}
        self._files: list[IO[bytes]] = []

    def __enter__(self) -> GraphLauncher:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def start(
        self,
        kind: str,
        params: Mapping[str, Any] | None = None,
        *,
        name: str | None = None,
        extra_args: Iterable[str] = (),
    ) -> NodeProcess:
        """Start one node process.

        :param kind: the node kind.
        :param params: its parameters (written to ``<log_dir>/<name>.yaml``).
        :param name: its node name (the kind's ROS name by default); unique per launcher.
        :param extra_args: more arguments before the kind (``-v``).
        :return: the process.
        :raises ValueError: for a name already started.
        """
        return self.compose(
            {kind: params or {}}, names={kind: name} if name else None, extra_args=extra_args
        )[0]

    def compose(
        self,
        nodes: Mapping[str, Mapping[str, Any]],
        *,
        names: Mapping[str, str] | None = None,
        extra_args: Iterable[str] = (),
    ) -> list[NodeProcess]:
        """Start nodes in one process with intra-process delivery (a
        :class:`~bilinear_aod.graph.runner.ComponentContainer`); one node is a plain node
        process.

        The process is named, and its log and parameter file are named, after its first node.

        :param nodes: node kind -> its parameters (all in ``<log_dir>/<first name>.yaml``).
        :param names: node kind -> its node name (the kind's ROS name by default); unique
            per launcher.
        :param extra_args: more arguments before the kinds (``-v``).
        :return: one entry per node, all of the same process.
        :raises ValueError: for no node, or a name already started.
        """
        if not nodes:
            raise ValueError('compose() needs at least one node')
        chosen = {k: (names or {}).get(k) or node_class(k).NAME for k in nodes}
        for name in chosen.values():
            if name in self.nodes:
                raise ValueError(f'a node named {name!r} was already started')
        first = next(iter(chosen.values()))
        params_path = self.log_dir / f'{first}.yaml'
        params_path.write_text(
            yaml.safe_dump(
                {f'/**/{chosen[k]}': {'ros__parameters': dict(p)} for k, p in nodes.items()},
                sort_keys=False,
            ),
            encoding='utf-8',
        )
        log_path = self.log_dir / f'{first}.log'
        log = open(log_path, 'ab')  # noqa: SIM115 - closed in stop()
        self._files.append(log)
        named = [a for k in nodes for a in ('--name', f'{k}={chosen[k]}')]
        cmd = [
            sys.executable,
            '-m',
            'bilinear_aod.cli.node',
            *extra_args,
            *nodes,
            *named,
            '--params-file',
            str(params_path),
            '--domain',
            str(self.domain_id),
            '--namespace',
            self.namespace,
        ]
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            env=self.env,
            process_group=0,
            preexec_fn=_die_with_parent if sys.platform.startswith('linux') else None,
        )
        started = []
        for kind, name in chosen.items():
            node = NodeProcess(kind, name, proc, log_path, params_path)
            self.nodes[name] = node
            started.append(node)
        return started

    def wait(self, name: str, timeout: float | None = None) -> int | None:
        """Wait for a node to exit.

        :param name: its name.
        :param timeout: seconds (``None``: forever).
        :return: its exit status, or ``None`` if it is still running.
        """
        try:
            return self.nodes[name].proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self, name: str) -> None:
        """SIGKILL a node (a crash) and reap it."""
        node = self.nodes[name]
        if node.alive():
            node.proc.kill()
        node.proc.wait()

    def remove(self, name: str) -> NodeProcess:
        """Forget a node that has exited, so that its name can be started again.

        :param name: its name.
        :return: the old process.
        """
        node = self.nodes.pop(name)
        if node.alive():
            raise ValueError(f'{name} is still running')
        return node

    def stop(self, order: Iterable[str] | None = None, *, grace_s: float = 15.0) -> dict[str, int]:
        """Stop nodes one after the other: SIGINT, then SIGKILL after ``grace_s``.

        :param order: node names in stopping order; default: policies first, recorders last,
            each after the one before has exited; nodes not named are stopped after them.
        :param grace_s: seconds each node gets to exit cleanly.
        :return: name -> exit status.
        """
        names = list(order) if order is not None else self._default_order()
        names += [n for n in self.nodes if n not in names]
        status: dict[str, int] = {}
        for name in names:
            node = self.nodes.get(name)
            if node is None:
                continue
            if node.alive():
                node.proc.send_signal(signal.SIGINT)
                try:
                    node.proc.wait(grace_s)
                except subprocess.TimeoutExpired:
                    node.proc.kill()
                    node.proc.wait()
            status[name] = int(node.proc.returncode)
        for f in self._files:
            f.close()
        self._files = []
        return status

    def _default_order(self) -> list[str]:
        return sorted(self.nodes, key=lambda n: stop_rank(node_class(self.nodes[n].kind)))

    def pids(self) -> list[int]:
        """Process ids of the nodes started (one per container)."""
        return list(dict.fromkeys(n.pid for n in self.nodes.values()))


def _heard(
    domain_id: int, builtin_topic: str, listen_s: float, seen: Callable[[Any, bytes], bool]
) -> bool:
    """Listen on a domain's built-in topic for ``listen_s``; whether ``seen(sample, own_guid)``."""
    from cyclonedds import builtin
    from cyclonedds.domain import Domain, DomainParticipant

    from bilinear_aod.graph.dds import (
        DiscoveryRange,
        _env_discovery_range,
        _env_static_peers,
        discovery_config,
    )

    # listen as the launcher's children discover: LOCALHOST unless the user chose a range
    reach = (
        _env_discovery_range()
        if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip()
        else DiscoveryRange.LOCALHOST
    )
    config = discovery_config(reach, _env_static_peers(), tag=f'aod_probe_{os.getpid()}')
    domain = Domain(domain_id, config) if config else None
    participant = DomainParticipant(domain_id)
    try:
        reader = builtin.BuiltinDataReader(participant, getattr(builtin, builtin_topic))
        own = participant.guid
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            time.sleep(0.05)
            if any(seen(s, own) for s in reader.read(N=256)):
                return True
        return False
    finally:
        participant.__del__()
        if domain is not None:
            domain.__del__()


def free_domain(
    candidates: Iterable[int] | None = None, *, listen_s: float = 0.5, seed: int | None = None
) -> int:
    """A DDS domain in 1..200 where no participant of this host (or the discovery range) is.

    Each candidate is probed by a participant that listens for others for ``listen_s``.

    :param candidates: domains to try, in order (default: 1..200 in a random order).
    :param listen_s: seconds to listen on each.
    :param seed: seeds the random order.
    :return: the first domain where nobody was seen.
    :raises RuntimeError: when every candidate is in use.
    """
    order = list(candidates) if candidates is not None else list(range(1, 201))
    if candidates is None:
        random.Random(seed).shuffle(order)
    for domain_id in order[:50]:
        other = _heard(
            domain_id, 'BuiltinTopicDcpsParticipant', listen_s, lambda s, own: s.key != own
        )
        if not other:
            return domain_id
    raise RuntimeError(f'no free DDS domain among {order[:50]}: set ROS_DOMAIN_ID')


def graph_running(domain_id: int, namespace: str = NAMESPACE, *, listen_s: float = 1.0) -> bool:
    """Whether a graph already runs on a domain under a namespace (a writer of its episodes).

    :param domain_id: the DDS domain.
    :param namespace: the graph's namespace.
    :param listen_s: seconds to listen for its endpoints.
    :return: whether some participant writes ``<namespace>/episode`` there.
    """
    from bilinear_aod.graph.dds import resolve_topic

    name = 'rt' + resolve_topic('episode', namespace)
    return _heard(
        domain_id, 'BuiltinTopicDcpsPublication', listen_s, lambda s, _own: s.topic_name == name
    )


def process_children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from ``/proc``; empty where it is not readable).

    :param pid: the parent.
    :return: its children's pids.
    """
    out = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return out
