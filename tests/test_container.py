"""Several nodes in one process: intra-process delivery, DDS beside it, the node verb."""

from __future__ import annotations

import json
import time
from typing import Any, ClassVar

from conftest import announced, private_domain
import numpy as np
import pytest

from bilinear_aod.graph import dds
from bilinear_aod.graph.runner import ComponentContainer
from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import decode, encode
from bilinear_aod.nodes import NodeLogic, Ports

NEXT_VIEW = 'bilinear_aod_interfaces/msg/NextView'


class _Talker(NodeLogic):
    """Publishes a NextView on each :meth:`say`, and listens to the topic itself."""

    NAME = 'talker'
    PUBLISHES: ClassVar[tuple[str, ...]] = ('next_view',)

    def __init__(self, params: Any, ports: Ports) -> None:
        super().__init__(params, ports)
        self.heard: list[Any] = []
        self.said: list[Any] = []

    def subscriptions(self) -> dict[str, Any]:
        return {'next_view': self.heard.append}

    def say(self, step: int) -> Any:
        msg = m.next_view(
            1_000 + step, episode_id='e-1', step=step, scene_id='000001', current_index=0,
            action_id=0, direction=0, step_size=1, requested_index=1,
        )  # fmt: skip
        self.said.append(msg)
        self.publish('next_view', msg)
        return msg


class _Listener(NodeLogic):
    NAME = 'listener'

    def __init__(self, params: Any, ports: Ports) -> None:
        super().__init__(params, ports)
        self.heard: list[Any] = []
        self.flushes = 0

    def subscriptions(self) -> dict[str, Any]:
        return {'next_view': self.heard.append}

    def flush(self) -> None:
        self.flushes += 1


class _RawListener(_Listener):
    NAME = 'raw_listener'
    RAW = True


@pytest.fixture
def container() -> Any:
    bus = dds.Bus('talker', domain_id=private_domain(), discovery_range='LOCALHOST')
    run = ComponentContainer(bus)
    try:
        yield run
    finally:
        run.close()


def _nodes(run: ComponentContainer) -> tuple[_Talker, _Listener, _RawListener]:
    talker = run.add(_Talker, None).node
    listener = run.add(_Listener, None).node
    raw = run.add(_RawListener, None).node
    assert isinstance(talker, _Talker) and isinstance(listener, _Listener)
    assert isinstance(raw, _RawListener)
    return talker, listener, raw


def test_hosted_nodes_get_each_others_messages_as_objects_and_never_their_own(
    container: ComponentContainer,
) -> None:
    talker, listener, raw = _nodes(container)
    sent = [talker.say(step) for step in range(3)]
    assert listener.heard == [] and container.spin_some() == 6
    assert all(got is want for got, want in zip(listener.heard, sent, strict=True))
    assert raw.heard == [encode(msg, NEXT_VIEW) for msg in sent]
    assert decode(raw.heard[0], NEXT_VIEW).step == 0
    assert talker.heard == []  # a node never gets its own publications
    assert listener.flushes == 1 and container.intra_process == 6
    # with no reader outside the process nothing went to DDS
    assert container.nodes[0].publishers['next_view'].published == 0


def test_a_message_that_does_not_fit_its_type_fails_its_publication_and_reaches_nobody(
    container: ComponentContainer,
) -> None:
    """Serialised once at publication, for the raw subscriber: the error goes to the
    publishing handler (as with a node of its own), not into the container's round."""
    from bilinear_aod.interfaces.errors import WireError

    talker, listener, raw = _nodes(container)
    bad = m.next_view(
        1, episode_id='e-1', step=0, scene_id='000001', current_index=0, action_id=0,
        direction=0, step_size=1, requested_index=1,
    )  # fmt: skip
    bad.step = 'not a number'
    with pytest.raises(WireError):
        talker.publish('next_view', bad)
    assert container.spin_some() == 0 and listener.heard == [] and raw.heard == []
    talker.say(1)  # the container goes on
    assert container.spin_some() == 2 and [x.step for x in listener.heard] == [1]


class _Echo(_Talker):
    """Answers each NextView with the next step, on the same topic."""

    NAME = 'echo'

    def subscriptions(self) -> dict[str, Any]:
        return {'next_view': self._answer}

    def _answer(self, msg: Any) -> None:
        self.heard.append(msg)
        self.say(int(msg.step) + 1)


def test_what_a_handler_publishes_is_handed_over_in_the_next_round(
    container: ComponentContainer,
) -> None:
    talker = container.add(_Talker, None).node
    echo = container.add(_Echo, None).node
    assert isinstance(talker, _Talker) and isinstance(echo, _Echo)
    talker.say(0)
    # one round hands over what was queued before it: the echo's answer waits, so that a
    # loop of nodes (server, detector, policy) leaves the ticks and DDS their turn
    assert container.spin_some() == 1
    assert [x.step for x in echo.heard] == [0] and talker.heard == []
    assert container.spin_some() == 1
    assert [x.step for x in talker.heard] == [1] and len(echo.heard) == 1  # not its own
    assert container.spin_some() == 0


def test_match_counts_add_the_hosted_peers_to_the_remote_ones(
    container: ComponentContainer,
) -> None:
    _nodes(container)
    talker, listener = container.nodes[0], container.nodes[1]
    assert talker.node.ports.matched('pub', 'next_view') == 2  # listener and raw_listener
    assert listener.node.ports.matched('sub', 'next_view') == 1  # the talker
    assert listener.node.ports.matched('sub', 'image') == 0
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        reader = b.subscribe('next_view', got.append)
        assert talker.publishers['next_view'].wait_for_subscribers(1, 30)
        assert talker.node.ports.matched('pub', 'next_view') == 3
        msg = talker.node.say(7)  # type: ignore[attr-defined]
        assert reader.wait_for_publishers(1, 30)
        container.spin_some()  # hands it over in process, then sends it
        deadline = time.monotonic() + 30
        while not got and time.monotonic() < deadline:
            b.spin_once(0.1)
        # the reader outside got a copy over DDS, the hosted ones the object
        assert [g.step for g in got] == [7] and got[0] is not msg
        assert container.nodes[1].node.heard == [msg]  # type: ignore[attr-defined]
        assert talker.publishers['next_view'].published == 1


def test_a_reader_outside_is_written_to_from_its_match_on_and_dropped_after_it_leaves(
    container: ComponentContainer,
) -> None:
    from bilinear_aod.graph import runner

    _nodes(container)
    talker = container.nodes[0]
    pub = talker.publishers['next_view']
    talker.node.say(0)  # type: ignore[attr-defined]
    container.spin_some()
    assert pub.published == 0  # nobody outside
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        reader = b.subscribe('next_view', got.append)
        assert pub.wait_for_subscribers(1, 30) and reader.wait_for_publishers(1, 30)
        # the zero counted a moment ago is not trusted: the first message after the match
        # goes out, and every one after it
        for step in (1, 2, 3):
            talker.node.say(step)  # type: ignore[attr-defined]
        container.spin_some()
        assert pub.published == 3
        deadline = time.monotonic() + 30
        while len(got) < 3 and time.monotonic() < deadline:
            b.spin_once(0.1)
        assert [g.step for g in got] == [1, 2, 3]
    deadline = time.monotonic() + 30
    while pub.matched() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pub.matched() == 0
    time.sleep(2 * runner._OUTSIDE_CHECK_S)  # the last yes has expired
    talker.node.say(4)  # type: ignore[attr-defined]
    container.spin_some()
    assert pub.published == 3  # nothing was sent to the reader that left
    assert [x.step for x in container.nodes[1].node.heard] == [0, 1, 2, 3, 4]  # type: ignore[attr-defined]


def test_a_busy_loop_of_hosted_nodes_still_takes_dds_samples(
    container: ComponentContainer,
) -> None:
    """Two hosted nodes that answer each other keep in-process messages queued at every round;
    a sample from outside still gets its turn (the container polls DDS every millisecond)."""

    class _ImagePong(_Pong):
        def subscriptions(self) -> dict[str, Any]:
            return {'next_view': self._answer, 'image': self.heard.append}

    container.add(_Ping, None)
    pong = container.add(_ImagePong, None)
    container.nodes[0].node.say(0)  # type: ignore[attr-defined]
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        image = b.publisher('image')
        assert image.wait_for_subscribers(1, 30)
        assert pong.subscriptions['image'].wait_for_publishers(1, 30)
        image.publish(m.image(np.zeros((2, 2, 3), np.uint8), 5))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            assert container._local, 'the ping-pong stopped'
            container.spin_some()
            images = [x for x in pong.node.heard if hasattr(x, 'encoding')]  # type: ignore[attr-defined]
            if images:
                break
        assert [x.header.stamp.nanosec for x in images] == [5]


class _Ping(_Echo):
    NAME = 'ping'


class _Pong(_Echo):
    NAME = 'pong'


def _outside_reader(container: ComponentContainer, b: dds.Bus, got: list[Any]) -> None:
    # deep enough to keep every sample a test sends before it reads
    reader = b.subscribe('next_view', got.append, depth=1000)
    for h in container.nodes:
        assert h.publishers['next_view'].wait_for_subscribers(1, 30)
    assert reader.wait_for_publishers(len(container.nodes), 30)


def _logging(write: Any, steps: list[int]) -> Any:
    def call(payload: bytes) -> None:
        steps.append(int(decode(payload, NEXT_VIEW).step))
        write(payload)

    return call


def _read(b: dds.Bus, got: list[Any], n: int) -> list[int]:
    deadline = time.monotonic() + 30
    while len(got) < n and time.monotonic() < deadline:
        b.spin_once(0.1)
    return [int(g.step) for g in got]


def test_a_busy_container_sends_what_readers_outside_get_together_and_in_order(
    container: ComponentContainer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While in-process messages are queued (a ping-pong queues one at every round), what
    goes to readers outside waits, then goes out in publication order: once the first has
    waited ``_SEND_WITHIN_S``, or once ``_SEND_BYTES`` wait."""
    from bilinear_aod.graph import runner

    container.add(_Ping, None)
    container.add(_Pong, None)
    pubs = [h.publishers['next_view'] for h in container.nodes]
    sent: list[int] = []  # the order the two writers write in
    for pub in pubs:
        monkeypatch.setattr(pub, 'publish_raw', _logging(pub.publish_raw, sent))
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        _outside_reader(container, b, got)
        monkeypatch.setattr(runner, '_SEND_WITHIN_S', 3600.0)
        container.nodes[0].node.say(0)  # type: ignore[attr-defined]
        for _ in range(5):
            assert container.spin_some() == 1 and container._local
        assert sum(p.published for p in pubs) == 0  # six written, none sent yet
        monkeypatch.setattr(runner, '_SEND_WITHIN_S', 0.0)
        container.spin_some()
        assert sum(p.published for p in pubs) == 7 and sent == list(range(7))
        assert sorted(_read(b, got, 7)) == list(range(7))
        # a burst never holds more than _SEND_BYTES: here each sample goes at once
        monkeypatch.setattr(runner, '_SEND_WITHIN_S', 3600.0)
        monkeypatch.setattr(runner, '_SEND_BYTES', 1)
        container.spin_some()
        assert sum(p.published for p in pubs) == 8 and sent == list(range(8))
        assert sorted(_read(b, got, 8)) == list(range(8))


def _held_ping_pong(
    container: ComponentContainer, monkeypatch: pytest.MonkeyPatch, b: dds.Bus, got: list[Any]
) -> Any:
    """A ping-pong whose three first steps wait to be sent (no deadline comes); the ping."""
    from bilinear_aod.graph import runner

    monkeypatch.setattr(runner, '_SEND_WITHIN_S', 3600.0)
    container.add(_Ping, None)
    container.add(_Pong, None)
    ping = container.nodes[0]
    _outside_reader(container, b, got)
    ping.node.say(0)  # type: ignore[attr-defined]
    container.spin_some()
    container.spin_some()  # the pong's answer, and the ping's, wait
    assert ping.publishers['next_view'].published == 0
    return ping


def test_what_waits_is_sent_before_an_acknowledgement_is_awaited(
    container: ComponentContainer, monkeypatch: pytest.MonkeyPatch
) -> None:
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        ping = _held_ping_pong(container, monkeypatch, b, got)
        # what the policy's recorder check does: nothing is acknowledged that was not sent
        assert ping.node.ports.acked('next_view', 10.0)
        assert ping.publishers['next_view'].published == 2
        assert sorted(_read(b, got, 3)) == [0, 1, 2]


def test_what_waits_still_goes_out_when_closing_fails(
    container: ComponentContainer, monkeypatch: pytest.MonkeyPatch
) -> None:
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        ping = _held_ping_pong(container, monkeypatch, b, got)

        def broken() -> None:
            raise RuntimeError('a node that cannot close')

        monkeypatch.setattr(ping.node, 'close', broken)
        with pytest.raises(RuntimeError, match='cannot close'):
            container.close()
        sent = container.nodes[0].publishers['next_view'].published
        sent += container.nodes[1].publishers['next_view'].published
        # the ping-pong went on while closing; every step of it reached the reader
        assert sent > 3 and container.bus.closed
        assert sorted(_read(b, got, sent)) == list(range(sent))


def test_what_waits_at_close_goes_out(container: ComponentContainer) -> None:
    talker, _, _ = _nodes(container)
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        reader = b.subscribe('next_view', got.append)
        assert container.nodes[0].publishers['next_view'].wait_for_subscribers(1, 30)
        assert reader.wait_for_publishers(1, 30)
        talker.say(9)
        assert container._outgoing  # written, not sent
        container.close()
        assert _read(b, got, 1) == [9]
        container.close()  # a second time: nothing


def test_a_sample_cyclone_refuses_is_counted_and_logged_and_the_rest_go_out(
    container: ComponentContainer,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    from bilinear_aod.interfaces.errors import WireError

    container.add(_Ping, None)
    container.add(_Pong, None)
    pub = container.nodes[0].publishers['next_view']
    real = pub.publish_raw
    calls: list[bytes] = []

    def refuse_first(payload: bytes) -> None:
        calls.append(payload)
        if len(calls) == 1:
            raise WireError(NEXT_VIEW, 'Cyclone refused a sample on /aod/next_view (-1)')
        real(payload)

    monkeypatch.setattr(pub, 'publish_raw', refuse_first)
    with dds.Bus('outsider', domain_id=container.bus.domain_id, discovery_range='LOCALHOST') as b:
        got: list[Any] = []
        _outside_reader(container, b, got)
        container.nodes[0].node.say(0)  # type: ignore[attr-defined]
        for _ in range(3):
            container.spin_some()
        container.send()
        assert container.refused == 1 and len(calls) == 2
        assert 'refused a sample on /aod/next_view (-1) (1 refused so far)' in caplog.text
        assert sorted(_read(b, got, 3)) == [1, 2, 3]  # the ping's step 0 was refused


def test_the_participant_announces_every_hosted_node(container: ComponentContainer) -> None:
    _nodes(container)
    latest = announced(container.bus)
    nodes = {n.node_name: n for n in latest.node_entities_info_seq}
    assert list(nodes) == ['talker', 'listener', 'raw_listener']
    talker, listener = container.nodes[0], container.nodes[1]
    assert [bytes(g.data) for g in nodes['talker'].writer_gid_seq] == [
        talker.publishers['next_view'].gid
    ]
    assert [bytes(g.data) for g in nodes['listener'].reader_gid_seq] == [
        listener.subscriptions['next_view'].gid
    ]
    assert list(nodes['listener'].writer_gid_seq) == []


def test_two_nodes_of_one_name_are_refused(container: ComponentContainer) -> None:
    assert container.add(_Listener, None).name == 'talker'  # the first is named as the bus
    container.add(_Listener, None)
    with pytest.raises(ValueError, match="named 'listener'"):
        container.add(_Listener, None)
    with pytest.raises(ValueError, match='hosts no node'):
        container.bus.publisher('image', node='nobody')


def test_the_node_verb_takes_several_kinds(capsys: pytest.CaptureFixture[str]) -> None:
    from bilinear_aod.cli import main

    assert main(['node', 'detector', 'policy', '--list-params', '--json']) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [e['node'] for e in listed] == ['detector_stub', 'policy']
    assert main(['node', 'detector', 'policy', '--name', 'x']) == 2
    assert 'say which: --name KIND=NAME' in capsys.readouterr().err
    assert main(['node', 'detector', 'policy', '--name', 'recorder=x']) == 2
    assert "'recorder' is not among the kinds" in capsys.readouterr().err
    assert main(['node', 'detector', 'policy', '-p', 'episdoes=3']) == 2
    assert 'none of detector, policy has it' in capsys.readouterr().err
    assert main(['node', 'policy', 'policy']) == 2
    assert 'a kind given twice' in capsys.readouterr().err
