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


def _open_fds():
    return len(os.listdir("/proc/self/fd"))


def test_large_bytes_results_come_back_whole_in_every_form_and_leave_no_descriptor(tmp_path):
    from pcbgantry.outputs import write_bytes_atomic
    from pcbgantry.parallel import SPILL_BYTES

    before = _open_fds()
    data = os.urandom(3 * SPILL_BYTES + 12345)
    for value in (data, bytearray(data), data[:SPILL_BYTES - 1], [data[:1000]] * 3000):
        got = Pending(lambda v=value: v).result()
        assert got == value and len(got) == len(value)
    got = Pending(lambda: data).result()
    assert bytes(got) == data and bytes(got.view()) == data
    write_bytes_atomic(tmp_path / "f.bin", got)  # what write_all does with a table
    assert (tmp_path / "f.bin").read_bytes() == data
    with open(tmp_path / "g.bin", "wb") as fh:  # after what the file already holds
        fh.write(b"head")
        got.write_to(fh)
        fh.write(b"tail")
    assert (tmp_path / "g.bin").read_bytes() == b"head" + data + b"tail"
    del got
    assert _open_fds() == before


# ----------------------------------------------------------------------------------------------
# Worker: a child forked early that runs calls sent to it later

WARMED = {"by": None}


def warm_here():
    WARMED["by"] = os.getpid()


def who_warmed(x):
    return WARMED["by"], os.getpid(), x


def fails(msg):
    raise KeyError(msg)


def sleep_then(x, s):
    import time

    time.sleep(s)
    return x


def spool_files():
    import glob

    return set(glob.glob("/dev/shm/pcbgantry-*"))


def test_worker_runs_calls_in_its_own_process_after_warming():
    w = parallel.Worker(warm=warm_here)
    try:
        a = w.submit(who_warmed, 1)
        b = w.submit(who_warmed, 2)
        (wb, pb, xb), (wa, pa, xa) = b.result(), a.result()  # asked out of order
        assert (xa, xb) == (1, 2)
        if w.forked:
            assert pa == pb != os.getpid()
            assert wa == wb == pa  # warm() ran in the worker before the calls
            assert WARMED["by"] is None  # ... and not here
        else:
            assert pa == os.getpid()
    finally:
        w.close()


def test_worker_large_arguments_and_results_round_trip_and_leave_no_file():
    before = spool_files()
    a = np.random.default_rng(3).standard_normal((500, 500))  # 2 MB: through a spool file
    w = parallel.Worker()
    try:
        got = w.submit(np.linalg.inv, a).result()
        assert np.array_equal(got, np.linalg.inv(a))
    finally:
        w.close()
    assert spool_files() <= before


def test_worker_exceptions_come_back_and_the_worker_goes_on():
    w = parallel.Worker()
    try:
        bad = w.submit(fails, "no such aperture D11")
        good = w.submit(who_warmed, 5)
        with pytest.raises(KeyError, match="D11"):
            bad.result()
        assert good.result()[2] == 5
    finally:
        w.close()


def test_worker_serial_when_asked(monkeypatch):
    monkeypatch.setenv("PCBGANTRY_SERIAL", "1")
    w = parallel.Worker(warm=warm_here)
    assert not w.forked
    assert w.submit(who_warmed, 7).result()[1:] == (os.getpid(), 7)
    w.close()


def test_a_killed_worker_is_an_error_not_a_hang():
    w = parallel.Worker()
    if not w.forked:  # one core or no fork: the call runs here, nothing to kill
        assert w.submit(sleep_then, 1, 0).result() == 1
        return
    t = w.submit(sleep_then, 1, 30)
    os.kill(w._lanes[0].pid, signal.SIGKILL)
    with pytest.raises(ChildError):
        t.result()
    w.close()


def test_closing_a_busy_worker_does_not_wait_for_it():
    import time

    w = parallel.Worker()
    if not w.forked:  # the call would run here when asked for; it is never asked
        w.close()
        return
    w.submit(sleep_then, 1, 30)
    t0 = time.perf_counter()
    w.close()
    assert time.perf_counter() - t0 < 10


def test_two_lanes_start_warm_and_run_calls_side_by_side():
    w = parallel.Worker(warm=warm_here, lanes=2)
    try:
        a = w.submit(sleep_then, "a", 1.0)  # the idle lanes take one each
        b = w.submit(who_warmed, "b")
        wb, pb, _ = b.result()
        assert a.result() == "a"
        if w.forked:
            pa = w.submit(who_warmed, "c")  # both lanes idle again: the first takes it
            # the sibling was forked from the first lane after warm() ran there
            assert wb == w._lanes[0].pid and pb not in (wb, os.getpid())
            assert pa.result()[1] == wb
    finally:
        w.close()


OTHERS = {"by": None}


def warm_other():
    OTHERS["by"] = os.getpid()


def who_warmed_other(x):
    return OTHERS["by"], os.getpid(), x


def test_other_lanes_run_their_own_warming_the_first_does_not():
    w = parallel.Worker(warm=warm_here, lanes=2, warm_others=warm_other)
    try:
        a = w.submit(sleep_then, "a", 1.0)  # holds the first lane
        b = w.submit(who_warmed_other, "b")  # so this goes to the second
        ob, pb, _ = b.result()
        assert a.result() == "a"
        if w.forked:
            assert ob == pb  # the second lane warmed itself, after it was forked
            first = w.submit(who_warmed_other, "c")  # both idle: the first lane takes it
            of, pf, _ = first.result()
            assert of is None and pf == w._lanes[0].pid
        else:  # no fork: calls run here, where no warming ran
            assert ob is None
    finally:
        w.close()


def test_a_busy_sibling_lane_is_killed_on_close():
    import time

    w = parallel.Worker(lanes=2)
    if not w.forked:
        w.close()
        return
    w.submit(sleep_then, 1, 0)  # lane 0
    w.submit(sleep_then, 2, 30)  # lane 1, still busy at close
    t0 = time.perf_counter()
    w.close()
    assert time.perf_counter() - t0 < 10


def scale_in_place(a, b, k):
    a *= k  # arrays built on the received mapping can be written to (the file is not)
    return a, b[::2].copy(), float(a.sum())


def test_large_arrays_travel_out_of_band_and_arrive_writable():
    before = spool_files()
    rng = np.random.default_rng(3)
    a = rng.random((300_000, 2))  # 4.8 MB: after the pickle stream, mapped by the reader
    b = rng.random(50_000)[::3]  # not contiguous: pickled in the stream
    w = parallel.Worker()
    try:
        got, half, total = w.submit(scale_in_place, a, b, 2.0).result()
        np.testing.assert_array_equal(got, a * 2.0)  # and back the same way
        np.testing.assert_array_equal(half, b[::2])
        assert total == pytest.approx(2.0 * a.sum())
        got[0, 0] = -1.0  # the parent's copy is writable too
        assert a[0, 0] != -1.0
    finally:
        w.close()
    assert spool_files() <= before  # every spool file removed by its reader
