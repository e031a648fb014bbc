"""The task node's test of whether a request's answering node is still the one it went to
(task_node/answering_peer.py), without a graph: endpoint ids and a clock given by the test."""

from __future__ import annotations

from task_node.answering_peer import GONE, RETURNED, AnsweringPeer


class Graph:
    def __init__(self, *ids):
        self.ids = frozenset(ids)
        self.now_s = 0.0

    def peer(self, sent_to=None) -> AnsweringPeer:
        return AnsweringPeer(lambda: self.ids, sent_to, 0.1, lambda: self.now_s)

    def later(self, ids, dt_s: float = 0.2):
        self.ids = frozenset(ids)
        self.now_s += dt_s


def test_a_successor_that_subscribed_before_the_wait_started_counts_as_returned():
    graph = Graph("dead", "successor")  # at the start of the wait, both listed
    assert graph.peer(sent_to=frozenset({"dead"})).event() == RETURNED
    assert graph.peer(sent_to=frozenset({"dead", "successor"})).event() is None
    assert graph.peer().event() is None  # without the ids at sending, nothing to compare


def test_a_successor_listed_in_place_of_the_killed_node_is_seen_although_the_count_is_the_same():
    graph = Graph("dead")
    peer = graph.peer(sent_to=frozenset({"dead"}))
    graph.later({"dead"})
    assert peer.event() is None
    graph.later({"successor"})
    assert peer.event() == RETURNED
    graph.later({"successor"})
    assert peer.event() == RETURNED, "an event stays until it is cleared"
    peer.clear()
    graph.later({"successor"})
    assert peer.event() is None


def test_a_node_that_left_the_graph_is_gone_and_looks_are_spaced_by_the_check_period():
    graph = Graph("alive")
    peer = graph.peer(sent_to=frozenset({"alive"}))
    graph.later(set(), dt_s=0.05)
    assert peer.event() is None, "looked again before the check period passed"
    graph.later(set(), dt_s=0.1)
    assert peer.event() == GONE
    peer.clear()
    graph.later({"successor"})
    assert peer.event() == RETURNED
