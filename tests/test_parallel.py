"""Work forked to another core gives what the same call gives in the caller."""

import os
import signal
import threading

import numpy as np
import pytest

from pcbgantry import parallel
from pcbgantry.parallel import ChildError, Pending


def heavy(n):
    rng = np.random.default_rng(n)
    a = rng.standard_normal((n, n))
    return {"pid": os.getpid(), "sum": float(a.sum()), "array": a @ a.T}


def test_result_equals_the_call_and_runs_elsewhere():
    expect = heavy(64)
    p = Pending(heavy, 64)
    got = p.result()
    assert got["sum"] == expect["sum"] and np.array_equal(got["array"], expect["array"])
    if parallel.can_fork():
        assert got["pid"] != os.getpid()
    assert p.result() is got or p.result() == got  # asking twice gives the same value


def test_exceptions_come_back_as_they_were_raised():
    def fail():
        raise ValueError("bad input at line 3")

    p = Pending(fail)
    with pytest.raises(ValueError, match="line 3"):
        p.result()


def test_serial_when_asked_or_when_threads_run(monkeypatch):
    monkeypatch.setenv("PCBGANTRY_SERIAL", "1")
    assert not parallel.can_fork()
    assert Pending(heavy, 8).result()["pid"] == os.getpid()
    monkeypatch.delenv("PCBGANTRY_SERIAL")
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not parallel.can_fork()  # forking beside another thread could copy a held lock
        assert Pending(heavy, 8).result()["pid"] == os.getpid()
    finally:
        stop.set()
        t.join()


def test_a_child_that_dies_is_an_error_not_a_hang():
    parent = os.getpid()

    def die():
        if os.getpid() == parent:  # not forked (one core, or threads running): nothing to kill
            return "ran in the caller"
        os.kill(os.getpid(), signal.SIGKILL)

    p = Pending(die)
    if parallel.can_fork():
        with pytest.raises(ChildError, match="no result"):
            p.result()
    else:
        assert p.result() == "ran in the caller"


def test_a_large_result_is_not_truncated():
    big = Pending(lambda: bytes(range(256)) * 40000).result()  # 10 MB: many pipe buffers
    assert big == bytes(range(256)) * 40000
