"""The vision node's bounded queue keeps the newest frames."""

import threading

import pytest
from xyt_vision.frame_queue import DropOldestQueue


def test_drops_the_oldest_and_counts():
    q = DropOldestQueue(2)
    assert [q.put(i) for i in range(5)] == [False, False, True, True, True]
    assert q.counts() == (5, 0, 3, 2)
    assert q.get(0.0) == 3 and q.get(0.0) == 4
    assert q.get(0.0) is None
    received, taken, dropped, queued = q.counts()
    assert received == taken + dropped + queued == 5


def test_resize_drops_beyond_the_new_bound():
    q = DropOldestQueue(5)
    for i in range(5):
        q.put(i)
    assert q.resize(2) == 3
    assert (q.get(0.0), q.get(0.0)) == (3, 4)
    with pytest.raises(ValueError, match="maxsize"):
        q.resize(0)
    with pytest.raises(ValueError, match="maxsize"):
        DropOldestQueue(0)


def test_get_waits_for_a_put_and_close_wakes_it():
    q = DropOldestQueue(1)
    got = []
    t = threading.Thread(target=lambda: got.append(q.get(30.0)))
    t.start()
    q.put("frame")
    t.join(10.0)
    assert got == ["frame"]
    t = threading.Thread(target=lambda: got.append(q.get(30.0)))
    t.start()
    q.close()
    t.join(10.0)
    assert not t.is_alive() and got == ["frame", None] and q.closed
