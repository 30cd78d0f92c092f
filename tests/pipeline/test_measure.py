"""The producer thread of the measurement stream: same items, same order; errors and early stops."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from tagvio.io.records import ImuSample
from tagvio.pipeline.measure import threaded


def _samples(n: int, fail_at: int | None = None) -> Iterator[ImuSample]:
    for i in range(n):
        if i == fail_at:
            raise ValueError(f"producer failed at {i}")
        yield ImuSample(i, np.full(3, float(i)), np.zeros(3))


def _workers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "tagvio-frontend"]


def test_same_items_in_the_same_order() -> None:
    got = list(threaded(_samples(500), maxsize=4))
    assert [s.t_ns for s in got] == list(range(500))
    assert all(s.gyro[0] == s.t_ns for s in got)
    assert not _workers()


def test_a_producer_error_is_raised_in_the_consumer() -> None:
    seen: list[int] = []
    with pytest.raises(ValueError, match="producer failed at 7"):
        for s in threaded(_samples(20, fail_at=7)):
            seen.append(s.t_ns)
    assert seen == list(range(7))
    assert not _workers()


def test_an_early_stop_of_the_consumer_stops_the_producer() -> None:
    produced: list[int] = []

    def endless() -> Iterator[ImuSample]:
        i = 0
        while True:
            produced.append(i)
            yield ImuSample(i, np.zeros(3), np.zeros(3))
            i += 1

    gen = threaded(endless(), maxsize=2)
    for s in gen:
        if s.t_ns == 10:
            break
    gen.close()  # what a for loop left by an exception or Ctrl-C does
    time.sleep(0.1)
    assert not _workers()
    assert len(produced) < 20  # the bounded queue held the producer back
