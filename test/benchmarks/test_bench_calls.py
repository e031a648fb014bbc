"""The bench's service calls, without a graph: an idempotent request whose answer was lost is
sent again; any other request is sent once."""

from __future__ import annotations

import pytest

from benchmarks.bench_cell import IDEMPOTENT_ATTEMPTS, BenchError, CellClient


class _Future:
    def __init__(self, answer):
        self.answer = answer

    def done(self) -> bool:
        return self.answer is not None

    def result(self):
        return self.answer


class _Client:
    """A server whose first ``lost`` answers never arrive."""

    def __init__(self, lost: int):
        self.lost, self.sent, self.removed = lost, 0, 0

    def service_is_ready(self) -> bool:
        return True

    def call_async(self, request):
        self.sent += 1
        return _Future(None if self.sent <= self.lost else f"answer to {request}")

    def remove_pending_request(self, future) -> None:
        self.removed += 1


class _Cell:
    """CellClient's spinning without an executor: a condition is met at once or never."""

    def spin_until(self, predicate, timeout_s: float, what: str, alive=None):
        result = predicate()
        if not result:
            raise BenchError(f"no {what} within {timeout_s:.0f} s")
        return result


def test_an_idempotent_request_whose_answer_was_lost_is_sent_again():
    client = _Client(lost=2)
    assert CellClient.call(_Cell(), client, "seed", "sim set_parameters",
                           idempotent=True) == "answer to seed"
    assert (client.sent, client.removed) == (3, 2)


def test_an_idempotent_request_gives_up_after_its_attempts():
    client = _Client(lost=IDEMPOTENT_ATTEMPTS)
    with pytest.raises(BenchError, match=f"{IDEMPOTENT_ATTEMPTS} requests"):
        CellClient.call(_Cell(), client, "seed", "sim set_parameters", idempotent=True)
    assert client.sent == IDEMPOTENT_ATTEMPTS


def test_any_other_request_is_sent_once():
    client = _Client(lost=1)
    with pytest.raises(BenchError, match="answer from sim/reset"):
        CellClient.call(_Cell(), client, "reset", "sim/reset")
    assert client.sent == 1
