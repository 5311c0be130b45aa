"""Work on a second core: GEOS calls on threads, everything else in a forked child.

Shapely releases the GIL inside GEOS, so two big unions or offsets overlap on two threads
(``both``, and ``geos_map`` for one vectorised call split in halves).

The heavy parts of `plan` that do not feed the moves (the coverage estimate, the figures) are
matplotlib's Agg rendering and Python, which hold the GIL, so threads would not overlap them
(``Pending``): a
forked child shares the parent's memory copy-on-write, so nothing has to be pickled on the way in,
only the result on the way out. Where forking is not safe or not useful (no fork, one core, other
threads running, PCBGANTRY_SERIAL=1) the function runs in the caller when its result is asked for,
with the same result and the same exceptions.
"""

from __future__ import annotations

import os
import pickle
import threading
import traceback

import numpy as np


def can_fork() -> bool:
    if os.environ.get("PCBGANTRY_SERIAL", "") not in ("", "0"):
        return False
    if not hasattr(os, "fork") or threading.active_count() != 1:
        return False  # a fork copies other threads' locks, held, and not the threads
    return cores() >= 2


class ChildError(RuntimeError):
    """The child died without a result (killed, or its result would not pickle)."""


class Pending:
    """A call running in a forked child (or deferred, where forking is not used)."""

    def __init__(self, fn, *args, **kwargs):
        self._call = (fn, args, kwargs)
        self._pid = None
        self._done = False
        self._value = None
        if can_fork():
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:  # the child: compute, send, leave without running the parent's exit code
                os.close(r)
                status = 0
                try:
                    payload = pickle.dumps((True, fn(*args, **kwargs)), protocol=pickle.HIGHEST_PROTOCOL)
                except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
                    status = 1
                    try:
                        payload = pickle.dumps((False, exc), protocol=pickle.HIGHEST_PROTOCOL)
                    except Exception:
                        payload = pickle.dumps((False, ChildError(traceback.format_exc())))
                try:
                    with os.fdopen(w, "wb") as fh:
                        fh.write(payload)
                finally:
                    os._exit(status)
            os.close(w)
            self._pid, self._pipe = pid, r

    def __del__(self):
        # never collected (the caller failed first): close the pipe, so a child still writing
        # gets EPIPE and ends, and reap it
        if not self._done and self._pid is not None:
            self._done = True
            try:
                os.close(self._pipe)
                os.waitpid(self._pid, 0)
            except OSError:
                pass

    def result(self):
        """The function's return value; its exception re-raised here if it raised."""
        if not self._done:
            self._done = True
            if self._pid is None:
                fn, args, kwargs = self._call
                self._value = (True, fn(*args, **kwargs))
            else:
                with os.fdopen(self._pipe, "rb") as fh:
                    data = fh.read()  # read to EOF before waiting: a full pipe would block the child
                _, status = os.waitpid(self._pid, 0)
                if not data:
                    self._value = (False, ChildError(f"worker process ended with status {status} and no result"))
                else:
                    try:
                        self._value = pickle.loads(data)
                    except Exception as exc:  # a result or exception that does not unpickle
                        self._value = (False, ChildError(f"worker result could not be read back: {exc}"))
        ok, value = self._value
        if not ok:
            raise value
        return value


def both(first, second):
    """(first(), second()), the second on a thread while the caller runs the first: for calls
    that spend their time in GEOS or numpy with the GIL released. Exceptions propagate."""
    box: list = []

    def run():
        try:
            box.append((True, second()))
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
            box.append((False, exc))

    t = threading.Thread(target=run, name="pcbgantry-geos", daemon=True)
    t.start()
    try:
        a = first()
    finally:
        t.join()
    ok, b = box[0]
    if not ok:
        raise b
    return a, b


GEOS_SPLIT_MIN = 2000  # geometries below which a call is not worth a thread


def geos_map(func, geoms: np.ndarray, *args, **kwargs) -> np.ndarray:
    """``func(geoms, *args, **kwargs)`` for a vectorised shapely function, its two halves on two
    threads; array arguments as long as ``geoms`` are split with it, others passed whole."""
    n = len(geoms)
    if n < GEOS_SPLIT_MIN or cores() < 2:
        return func(geoms, *args, **kwargs)
    h = n // 2

    def part(sl):
        a = [x[sl] if isinstance(x, np.ndarray) and x.ndim and len(x) == n else x for x in args]
        return func(geoms[sl], *a, **kwargs)

    lo, hi = both(lambda: part(slice(0, h)), lambda: part(slice(h, n)))
    return np.concatenate([lo, hi])


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
