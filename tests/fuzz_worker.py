"""A long-lived process that runs `pcbgantry` commands for the fuzz test, one job at a time.

Started by ``tests/fuzz_harness.py`` with an address-space limit (RLIMIT_AS) set before it runs,
so an input that takes memory without bound fails here, not in pytest. It imports pcbgantry once;
each job is one JSON line on stdin, ``{"argv": [...], "timeout_s": 20}``, and each answer one JSON
line on its own copy of stdout:
``{"rc": int | null, "stdout": str, "stderr": str, "error": str | null, "seconds": float}``
where ``error`` is the traceback of an exception that escaped ``cli.main`` (``rc`` is then null)
or "timeout" when the wall-clock bound (SIGALRM) was hit. Anything the library writes to file
descriptor 1 itself goes to stderr, not into the answers.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import sys
import time
import traceback


class Timeout(BaseException):
    """The job ran past its wall-clock bound (a BaseException, so no reader's handler takes it)."""


def _alarm(signum, frame):
    raise Timeout()


def run(argv: list[str], timeout_s: float) -> dict:
    from pcbgantry import cli

    out, err = io.StringIO(), io.StringIO()
    rc, error = None, None
    t0 = time.perf_counter()
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                if argv[0] == "__allocate__":  # the harness's own test: memory beyond the limit
                    bytearray(int(argv[1]))
                    rc = 0
                elif argv[0] == "__sleep__":  # and time beyond the alarm
                    time.sleep(float(argv[1]))
                    rc = 0
                else:
                    rc = cli.main(argv)
            except SystemExit as e:  # argparse
                rc = e.code if isinstance(e.code, int) else 2
    except Timeout:
        error = "timeout"
    except BaseException:  # noqa: BLE001 - every escape is the finding
        error = traceback.format_exc()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    return {"rc": rc, "stdout": out.getvalue(), "stderr": err.getvalue(), "error": error,
            "seconds": time.perf_counter() - t0}


def main() -> None:
    # answers go to a private copy of stdout; fd 1 itself to stderr
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    signal.signal(signal.SIGALRM, _alarm)
    import pcbgantry.cli  # noqa: F401 - imported once, before the first job
    import pcbgantry.board  # noqa: F401

    answers.write(json.dumps({"ready": True}) + "\n")
    for line in sys.stdin:
        job = json.loads(line)
        answers.write(json.dumps(run(job["argv"], float(job.get("timeout_s", 20.0)))) + "\n")


if __name__ == "__main__":
    main()
