"""TaggedInput: messages of a publisher discovery names late still come out in publication order.

A node takes its per-sample inputs from the expected peer only, by publisher GID. Messages that
arrive before discovery names their publisher are held, and the node takes them back
(``released()``) at the end of its batch. The CI failure this reproduces: a controller fed by
``smartbeam replay`` on a loaded machine answered sample 422 first and samples 0..421 after it,
because discovery named the replay between two messages of one batch.
"""
import pytest
from rclpy.serialization import serialize_message

from smartbeam_ros import topics
from smartbeam_ros.msgs import make_array
from smartbeam_ros.nodes.tagged import Held, TaggedInput
from smartbeam_ros.steps import Refused

PEER_GID = bytes(range(12)) + b'\x01\x02\x03\x04'
FOREIGN_GID = bytes(range(100, 112)) + b'\x01\x02\x03\x04'


class _Logger:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)

    error = info = warning


class _Endpoint:
    def __init__(self, name, gid):
        self.node_name, self.node_namespace, self.endpoint_gid = name, '/', list(gid)


class _Discovery:
    """The graph as a node sees it: publishers it has named so far."""

    def __init__(self):
        self.named = []
        self.logger = _Logger()

    def get_publishers_info_by_topic(self, topic):
        return list(self.named)

    def get_logger(self):
        return self.logger


def _message(k, gid, seq, run='r1'):
    msg = make_array([float(k), -float(k)], [('sensor', 2, 2), (topics.sample_label(k, run), 1, 1)])
    return serialize_message(msg), {'publisher_gid': {'data': gid}, 'publication_sequence_number': seq,
                                    'source_timestamp': seq * 1000}


def _answered(messages, batches, named_after, also_foreign=False):
    """The sample indices a node answers, in its order: ``messages`` come in ``batches`` (sizes)
    and discovery names the peer after ``named_after`` of them; the node takes each message as
    it comes and the released ones at the end of each batch, as controller_node does."""
    graph = _Discovery()
    inp = TaggedInput(graph, topics.SENSOR, 2, 'replay_node')
    out = []

    def take(raw, info):
        try:
            _, k, _, _, _ = inp.take(raw, info)
        except Held:
            return
        except Refused as exc:
            inp.refuse(exc)
            return
        out.append(k)

    i = 0
    for size in batches:
        for raw, info in messages[i:i + size]:
            if i == named_after:
                graph.named = [_Endpoint('replay_node', PEER_GID)]
                if also_foreign:
                    graph.named.append(_Endpoint('intruder', FOREIGN_GID))
                inp.refresh(force=True)
            take(raw, info)
            i += 1
        for raw, info in inp.released():
            take(raw, info)
    return out, inp


@pytest.mark.parametrize('named_after', [0, 1, 7, 8, 9, 19])
@pytest.mark.parametrize('batches', [[20], [8, 12], [1] * 20, [3, 5, 12]])
def test_a_peer_named_in_the_middle_of_a_batch_is_taken_in_publication_order(batches, named_after):
    messages = [_message(k, PEER_GID, k + 1) for k in range(20)]
    out, inp = _answered(messages, batches, named_after)
    assert out == list(range(20))
    assert not inp.held and not inp.sequences.lost


def test_a_foreign_publisher_named_late_is_refused_and_the_peer_kept_in_order():
    messages = []
    for k in range(10):
        messages.append(_message(k, PEER_GID, k + 1))
        messages.append(_message(1000 + k, FOREIGN_GID, k + 1))
    out, inp = _answered(messages, [7, 13], 5, also_foreign=True)
    assert out == list(range(10))
    assert inp.summary()['refused'] == {'foreign': 10}


def test_the_recorder_writes_a_publisher_named_late_in_publication_order():
    """The recorder's hold (its own, beside TaggedInput's): a message accepted while earlier
    ones of its publisher are still held is written after them, not before."""
    import types
    from smartbeam_ros.nodes.recorder_node import RecorderNode
    from smartbeam_ros.nodes.tagged import Drops
    from smartbeam_ros.steps import PeerFilter

    graph = _Discovery()
    written = []
    rec = types.SimpleNamespace(
        node=graph, failed_write=None, active=True, closed=False, held={}, _next_refresh=0.0,
        peers={topics.SENSOR: PeerFilter(topics.SENSOR, 'replay_node')},
        tags={topics.SENSOR: []}, counts={topics.SENSOR: 0}, _stamp_rate=None,
        _use_sim_time=False, _BagError=RuntimeError, drops=Drops(graph, 'the recorded topics'),
        writer=types.SimpleNamespace(write=lambda name, data, log_ns, pub_ns: written.append(data)))
    for method in ('_callback', '_refresh', '_release_held', '_receive_ns', '_now_ns'):
        setattr(rec, method, types.MethodType(getattr(RecorderNode, method), rec))
    rec.callbacks = {topics.SENSOR: rec._callback(topics.SENSOR)}
    messages = [_message(k, PEER_GID, k + 1) for k in range(10)]
    for i, (raw, info) in enumerate(messages):
        if i == 4:
            graph.named = [_Endpoint('replay_node', PEER_GID)]
            rec._next_refresh = 0.0   # the refresh in the next callback names the replay
        rec.callbacks[topics.SENSOR](raw, info)
        if i in (5, 9):
            rec._release_held()
    assert written == [raw for raw, _ in messages]
    assert rec.tags[topics.SENSOR] == list(range(10))


class _Writer:
    """A publisher whose readers match after ``after`` looks."""

    def __init__(self, topic, after):
        self.topic, self.after, self.looks = topic, after, 0
        self.publisher = self

    def get_subscription_count(self):
        self.looks += 1
        return 2 if self.looks > self.after else 1


def test_wait_for_readers_waits_with_the_given_wait_and_says_which_reader_is_missing():
    from smartbeam_ros.nodes.tagged import wait_for_readers
    graph = _Discovery()
    spins = []
    a, b = _Writer('/a', 3), _Writer('/b', 5)
    assert wait_for_readers(graph, [(a, 2), (b, 2)], 5.0, wait=spins.append)
    assert spins and all(s > 0 for s in spins) and not graph.logger.lines
    never = _Writer('/never', 10 ** 9)
    assert not wait_for_readers(graph, [(a, 2), (never, 2)], 0.05, wait=spins.append)
    assert graph.logger.lines == ['/never: 1 of 2 readers matched after 0.05 s; publishing anyway']
    # A node asked to stop (or a plant whose run ended) does not wait out the timeout.
    looks, lines = never.looks, len(graph.logger.lines)
    assert not wait_for_readers(graph, [(never, 2)], 1e6, waiting=lambda: False)
    assert never.looks - looks == 1 and len(graph.logger.lines) == lines
