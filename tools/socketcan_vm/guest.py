"""Guest-side helpers for commands run by tools/socketcan-vm (standard library only).

CLI (run inside the VM, e.g. ``tools/socketcan-vm -- python3 tools/socketcan_vm/guest.py ...``):

    guest.py with-candump --log PATH [--iface vcan0]... -- COMMAND...
        start ``candump -L IFACE...`` writing PATH, wait until its socket is bound,
        run COMMAND, then stop candump (SIGINT; it flushes) and exit with COMMAND's rc.
    guest.py wait-listeners IFACE N [--timeout S]
        wait until at least N CAN receivers (raw/bcm sockets, filters) are registered
        on IFACE: use it to know that a background process has opened its bus.

As a module: ``listeners(iface)``, ``wait_listeners(iface, n, timeout)``,
``start_candump(log, ifaces) -> Popen``, ``stop_candump(proc)``.
"""

from __future__ import annotations

import argparse
import glob
import os
import signal
import subprocess
import sys
import time


def listeners(iface: str) -> int:
    """Number of CAN receive-list entries on ``iface`` (/proc/net/can/rcvlist_*)."""
    n = 0
    for path in glob.glob("/proc/net/can/rcvlist_*"):
        try:
            with open(path) as f:
                for line in f:
                    parts = line.split()
                    if len(parts) >= 7 and parts[0] == iface:
                        n += 1
        except OSError:
            pass
    return n


def wait_listeners(iface: str, n: int, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while True:
        have = listeners(iface)
        if have >= n:
            return have
        if time.monotonic() > deadline:
            raise TimeoutError(f"{iface}: {have} CAN receivers after {timeout:g}s, wanted {n}")
        time.sleep(0.02)


def start_candump(log: str, ifaces: list[str], timeout: float = 30.0) -> subprocess.Popen:
    """Start ``candump -L`` (log-file format on stdout) into ``log``; return once bound."""
    before = {i: listeners(i) for i in ifaces}
    out = open(log, "wb")
    # -r: a big socket buffer so a slow (emulated) candump does not drop bursts
    proc = subprocess.Popen(["candump", "-L", "-r", "4194304", *ifaces], stdout=out, stderr=sys.stderr)
    out.close()
    try:
        for i in ifaces:
            wait_listeners(i, before[i] + 1, timeout)
    except TimeoutError:
        proc.kill()
        raise
    if proc.poll() is not None:
        raise RuntimeError(f"candump exited early with {proc.returncode}")
    return proc


def stop_candump(proc: subprocess.Popen, timeout: float = 10.0, log: str | None = None) -> int:
    """SIGINT candump (it closes its log cleanly) once it has caught up, and wait for it.

    Under emulation on a loaded host candump can lag its socket by a second or more, so a fixed
    pause lost the last frames: wait until its log has not grown for 0.5 s (at most 30 s)."""
    if log is not None and os.path.exists(log):
        last, still_since, t_end = -1, time.monotonic(), time.monotonic() + 30.0
        while time.monotonic() < t_end:
            size = os.path.getsize(log)
            if size != last:
                last, still_since = size, time.monotonic()
            elif time.monotonic() - still_since >= 0.5:
                break
            time.sleep(0.05)
    else:
        time.sleep(0.2)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="guest.py")
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("with-candump")
    w.add_argument("--log", required=True)
    w.add_argument("--iface", action="append")
    w.add_argument("command", nargs=argparse.REMAINDER)
    l = sub.add_parser("wait-listeners")
    l.add_argument("iface")
    l.add_argument("n", type=int)
    l.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args(argv)

    if args.cmd == "wait-listeners":
        try:
            wait_listeners(args.iface, args.n, args.timeout)
        except TimeoutError as e:
            print(f"guest.py: {e}", file=sys.stderr)
            return 1
        return 0

    cmd = list(args.command)
    if cmd and cmd[0] == "--":
        cmd = cmd[1:]
    if not cmd:
        ap.error("with-candump: no COMMAND")
    dump = start_candump(args.log, args.iface or ["vcan0"])
    try:
        rc = subprocess.call(cmd)
    finally:
        drc = stop_candump(dump, log=args.log)
    if drc not in (0, -signal.SIGINT):
        print(f"guest.py: candump exited with {drc}", file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
