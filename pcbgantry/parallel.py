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

A ``Worker`` is a child forked early, before the data exists: it imports what the work will need
(matplotlib takes half a second) while the parent reads the board, then runs calls sent to it in
order. Its calls and their arguments are pickled (large ones through a file in /dev/shm), so it
suits inputs of a few tens of MB; ``Pending`` suits larger ones.
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import tempfile
import threading
import traceback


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
        deferred = kwargs.pop("_deferred", False)
        self._call = (fn, args, kwargs)
        self._pid = None
        self._done = False
        self._value = None
        self._memfd = None
        if can_fork() and not deferred:
            r, w = os.pipe()
            if hasattr(os, "memfd_create"):
                self._memfd = os.memfd_create("pcbgantry-result", os.MFD_CLOEXEC)
            pid = os.fork()
            if pid == 0:  # the child: compute, send, leave without running the parent's exit code
                os.close(r)
                status = 0
                try:
                    value = fn(*args, **kwargs)
                    if self._memfd is not None and isinstance(value, (bytes, bytearray)) and len(value) >= SPILL_BYTES:
                        value = _spill(self._memfd, value)
                    payload = pickle.dumps((True, value), protocol=pickle.HIGHEST_PROTOCOL)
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

    def _close_memfd(self):
        if self._memfd is not None:
            fd, self._memfd = self._memfd, None
            os.close(fd)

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
        self._close_memfd()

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
                if self._value[0] and isinstance(self._value[1], _Spilled):
                    self._value = (True, self._value[1].read(self._memfd))
                self._close_memfd()
        ok, value = self._value
        if not ok:
            raise value
        return value


# A bytes result at least this large comes back through a memory file the child writes once and
# the parent maps (210 MB of moves.csv through pickle and a pipe cost 0.4 s in each process).
SPILL_BYTES = 1 << 20


class _Spilled:
    """Marker sent by the pipe for a bytes result of ``size`` left in the memory file."""

    def __init__(self, size: int):
        self.size = size

    def read(self, fd: int) -> "MemoryFile":
        return MemoryFile(os.dup(fd), self.size)


class MemoryFile:
    """A large bytes result left in the memory file the child wrote: ``len``, ``bytes()``, ``==``
    with bytes, ``view()`` (a mapped read-only memoryview) and ``write_to(fh)``, which copies it
    into a file inside the kernel (os.sendfile: half the time of writing it from a mapping)."""

    def __init__(self, fd: int, size: int):
        self._fd, self._size = fd, size

    def __len__(self) -> int:
        return self._size

    def __bytes__(self) -> bytes:
        return os.pread(self._fd, self._size, 0) if self._size else b""

    def __eq__(self, other) -> bool:
        if isinstance(other, MemoryFile):
            other = bytes(other)
        return bytes(self) == other if isinstance(other, (bytes, bytearray, memoryview)) else NotImplemented

    __hash__ = None

    def view(self) -> memoryview:
        import mmap

        return memoryview(mmap.mmap(self._fd, self._size, prot=mmap.PROT_READ))

    def write_to(self, fh) -> None:
        fh.flush()
        out, done = fh.fileno(), 0
        while done < self._size:
            sent = os.sendfile(out, self._fd, done, self._size - done)
            if sent == 0:
                raise OSError("sendfile wrote nothing")
            done += sent
        os.lseek(out, 0, os.SEEK_END)

    def __del__(self):
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def _spill(fd: int, value) -> _Spilled:
    view = memoryview(value)
    done = 0
    while done < len(view):
        done += os.write(fd, view[done:])
    return _Spilled(len(view))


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


def _failure(exc: BaseException) -> tuple:
    try:
        pickle.dumps(exc, protocol=pickle.HIGHEST_PROTOCOL)
        return (False, exc)
    except Exception:
        return (False, ChildError("".join(traceback.format_exception(exc))))


_INLINE_MAX = 4096  # a message longer than this goes through a file: pipes then never fill


def _spool_dir() -> str | None:
    return "/dev/shm" if os.access("/dev/shm", os.W_OK) else None


_OUT_OF_BAND_MIN = 1 << 16  # buffers (numpy arrays) at least this large skip the pickle stream
_ALIGN = 64


def _send(fd: int, obj) -> None:
    """One message: its pickle inline, or the name of a file holding it (the reader removes it).
    In a file, large buffers (pickle protocol 5, out of band) follow the pickle stream as they
    are, and the reader maps the file and builds the arrays on the mapping: no copy of them into
    the stream, no copy out of it (an 88 MB preview of 2.5 M moves: 0.9 s of the two processes'
    time sending through pickled bytes)."""
    big: list = []

    def keep_in_band(buf) -> bool:
        if buf.raw().nbytes < _OUT_OF_BAND_MIN:
            return True
        big.append(buf)
        return False

    data = pickle.dumps(obj, protocol=5, buffer_callback=keep_in_band)
    if len(data) > _INLINE_MAX or big:
        h, name = tempfile.mkstemp(prefix="pcbgantry-", dir=_spool_dir())
        with os.fdopen(h, "wb") as fh:
            # head: stream length, buffer count, then each buffer's offset and length
            sizes = [b.raw().nbytes for b in big]
            head_len = 16 + 16 * len(big)
            offsets, pos = [], -(-(head_len + len(data)) // _ALIGN) * _ALIGN
            for n in sizes:
                offsets.append(pos)
                pos += -(-n // _ALIGN) * _ALIGN
            fh.write(struct.pack("<QQ", len(data), len(big)))
            fh.write(b"".join(struct.pack("<QQ", o, n) for o, n in zip(offsets, sizes)))
            fh.write(data)
            for b, o in zip(big, offsets):
                fh.seek(o)
                fh.write(b.raw())
        data = b"F" + name.encode()
    else:
        data = b"P" + data
    msg = struct.pack("<I", len(data)) + data
    while msg:
        msg = msg[os.write(fd, msg):]


def _read_exact(fd: int, n: int) -> bytes | None:
    parts, got = [], 0
    while got < n:
        b = os.read(fd, n - got)
        if not b:
            return None
        parts.append(b)
        got += len(b)
    return b"".join(parts)


def _load_file(name: str):
    """A message ``_send`` left in a file: mapped (private: the arrays built on it may be
    written to, the file is not), the file removed at once."""
    import mmap

    try:
        with open(name, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            mm = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_COPY)
    finally:
        os.unlink(name)
    view = memoryview(mm)
    n_data, n_big = struct.unpack_from("<QQ", view, 0)
    spans = [struct.unpack_from("<QQ", view, 16 + 16 * k) for k in range(n_big)]
    head_len = 16 + 16 * n_big
    data = view[head_len:head_len + n_data]
    return pickle.loads(data, buffers=[view[o:o + n] for o, n in spans])


def _receive(fd: int):
    """The next message, or raise EOFError when the other end has closed."""
    head = _read_exact(fd, 4)
    if head is None:
        raise EOFError
    data = _read_exact(fd, struct.unpack("<I", head)[0])
    if data is None:
        raise EOFError
    if data[:1] == b"F":
        return _load_file(data[1:].decode())
    return pickle.loads(data[1:])


def _serve(req_r: int, res_w: int) -> None:
    """A worker's loop: run each call received, send back its result, until the input ends."""
    while True:
        try:
            seq, fn, args, kwargs = _receive(req_r)
        except EOFError:
            return
        try:
            out = (True, fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - every failure goes back
            out = _failure(exc)
        try:
            _send(res_w, (seq, out))
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            _send(res_w, (seq, _failure(exc)))


def _close(*fds: int) -> None:
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass


class _Lane:
    """One worker process as the parent sees it: its pipes, its pid once known, its calls."""

    def __init__(self, req: int, res: int, pid: int | None):
        self.req, self.res, self.pid = req, res, pid
        self.seq = 0
        self.answered = 0
        self.results: dict[int, tuple] = {}
        self.open = True

    @property
    def busy(self) -> int:
        return self.seq - self.answered

    def read(self) -> None:
        """Take in the lane's next message: a result, or the pid a sibling lane starts with."""
        msg = _receive(self.res)
        if msg[0] == "pid":
            self.pid = msg[1]
        else:
            self.results[msg[0]] = msg[1]
            self.answered += 1


class Worker:
    """Forked children that first run ``warm()`` (imports, caches) and then the calls given to
    ``submit``, each lane one call after another, while the parent goes on. With ``lanes`` > 1
    the first child forks the others once warm, so they start warm too; each of those others
    then runs ``warm_others()`` (warming that the first lane's calls do not need, so that lane
    is free for them sooner) before taking calls. Where forking is not
    used (see ``can_fork``), a call runs in the caller when its result is asked for, as with
    ``Pending``. The children end when the worker is closed or collected, or the parent ends."""

    def __init__(self, warm=None, lanes: int = 1, warm_others=None):
        self._lanes: list[_Lane] = []
        if not can_fork():
            return
        pipes = [(os.pipe(), os.pipe()) for _ in range(max(1, lanes))]  # ((req_r, req_w), (res_r, res_w))
        pid = os.fork()
        if pid == 0:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
            try:
                for (_, req_w), (res_r, _) in pipes:
                    _close(req_w, res_r)
                if warm is not None:
                    try:
                        warm()
                    except Exception:
                        pass  # warming is an optimisation: the calls will raise what matters
                siblings = []
                for k in range(1, len(pipes)):
                    child = os.fork()
                    if child == 0:
                        for j, ((req_r, _), (_, res_w)) in enumerate(pipes):
                            if j == 0 or j > k:  # the ones still open in the first lane
                                _close(req_r, res_w)
                        (req_r, _), (_, res_w) = pipes[k]
                        _send(res_w, ("pid", os.getpid()))
                        try:
                            if warm_others is not None:
                                try:
                                    warm_others()
                                except Exception:
                                    pass
                            _serve(req_r, res_w)
                        finally:
                            os._exit(0)
                    siblings.append(child)
                    _close(pipes[k][0][0], pipes[k][1][1])
                (req_r, _), (_, res_w) = pipes[0]
                _serve(req_r, res_w)
                _close(req_r, res_w)
                for child in siblings:
                    try:
                        os.waitpid(child, 0)
                    except OSError:
                        pass
            finally:
                os._exit(0)
        for k, ((req_r, req_w), (res_r, res_w)) in enumerate(pipes):
            _close(req_r, res_w)
            self._lanes.append(_Lane(req_w, res_r, pid if k == 0 else None))

    @property
    def forked(self) -> bool:
        return bool(self._lanes) and self._lanes[0].open

    def submit(self, fn, *args, **kwargs) -> "Pending | _Ticket":
        """Run ``fn(*args, **kwargs)`` in the least busy lane (``fn`` and the arguments must
        pickle); returns a handle whose ``result()`` is the value, or re-raises the exception."""
        if not self.forked:
            return Pending(fn, *args, _deferred=True, **kwargs)
        lane = min(self._lanes, key=lambda l: l.busy)
        lane.seq += 1
        try:
            _send(lane.req, (lane.seq, fn, args, kwargs))
        except OSError:
            lane.results[lane.seq] = (False, ChildError("worker process is gone"))
            lane.answered += 1
        return _Ticket(lane, lane.seq)

    def close(self) -> None:
        if not self.forked:
            return
        for lane in self._lanes:
            lane.open = False
            try:
                while lane.busy and lane.pid is None:  # a sibling's pid comes first on its pipe
                    lane.read()
                if lane.busy:  # still working on calls nobody will collect
                    os.kill(lane.pid, signal.SIGKILL)
            except (EOFError, OSError, Exception):
                pass
            _close(lane.req, lane.res)  # an idle lane ends at once, on the end of its input
        try:
            os.waitpid(self._lanes[0].pid, 0)  # the first lane waits for its siblings
        except OSError:
            pass

    def __del__(self):
        self.close()


class _Ticket:
    def __init__(self, lane: _Lane, seq: int):
        self._lane, self._seq, self._value = lane, seq, None

    def result(self):
        if self._value is None:
            lane = self._lane
            while self._seq not in lane.results:
                try:
                    lane.read()
                except (EOFError, OSError):
                    lane.results[self._seq] = (False, ChildError("worker process ended without a result"))
                except Exception as exc:  # a result that does not unpickle here
                    lane.results[self._seq] = (False, ChildError(f"worker result could not be read back: {exc}"))
            self._value = lane.results.pop(self._seq)
        ok, value = self._value
        if not ok:
            raise value
        return value


GEOS_SPLIT_MIN = 2000  # geometries below which a call is not worth a thread


def geos_map(func, geoms, *args, **kwargs):
    """``func(geoms, *args, **kwargs)`` for a vectorised shapely function, its two halves on two
    threads; array arguments as long as ``geoms`` are split with it, others passed whole."""
    import numpy as np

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
