"""The fuzz test's pieces: mutation operators on board files, the worker process that runs the
command line under a memory and time bound, and the check of the command-line contract.

Used by tests/test_fuzz.py (hypothesis draws the mutations) and by tools/fuzz_campaign.py
(random mutations, thousands at a time). A mutation is a list of ``(op, a, b)`` integer triples,
each applied in turn by ``mutate`` (the integers are reduced modulo what they index), so the same
triples give the same mutant anywhere.
"""

from __future__ import annotations

import json
import os
import re
import resource
import select
import shutil
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("fuzz_worker.py")

MEMORY_LIMIT_BYTES = 2 * 1024**3  # RLIMIT_AS of the worker
TIMEOUT_S = 20.0  # wall-clock bound of one command

# Numbers a mutation puts in place of one in the file
HOSTILE_NUMBERS = [b"1e400", b"-1e400", b"nan", b"1e300", b"0", b"-0", b"9" * 400, b"99999999",
                   b"100000", b"-1", b"1e-300", b"inf", b"0.0000001"]
# Statements a mutation inserts (Gerber, Excellon and G-code ones, into any file)
HOSTILE_STATEMENTS = [
    b"%SRX100000Y100000I1J1*%",
    b"%ADD10C,0*%",
    b"%ADD10C,1e400*%",
    b"%ADD10C,1e300*%",
    b"%ADD10R,1e300X1*%",
    b"%ADD10P,1X99999999*%",
    b"%ADD10C,nan*%",
    b"G36*\nX0Y0D02*\nX100000Y0D01*\nX100000Y100000D01*",  # a region never closed
    b"G36*\nX0Y0D02*\nX1000Y0D01*\nX1000Y1000D01*\nX0Y5D01*\nG37*",  # a ring not closed
    b"%AMBAD*1,1,$1/0,0,0*%\n%ADD13BAD,1*%\nD13*\nX0Y0D03*",  # a macro dividing by zero
    b"%AMBIG*1,1,1e400,0,0*%\n%ADD14BIG*%\nD14*\nX0Y0D03*",
    b"%AMPOL*5,1,99999999,0,0,1,0*%\n%ADD15POL*%\nD15*\nX0Y0D03*",
    b"%AMOUT*4,1,99999999,0,0,1,1,0*%\n%ADD16OUT*%\nD16*\nX0Y0D03*",
    b"%FSLAX66Y66*%",
    b"%MOIN*%",
    b"T1C1e300",
    b"T1C1e400",
    b"X1e400Y0",
    b"X" + b"9" * 400 + b"Y1",
    b"G1 X1e400 Y0",
    b"G0 X1e300 Z1e300",
    b"G2 X1 Y1 I0 J0",
    b"G1 F0",
    b"G4 P1e400",
    b"M02*",
]
N_OPS = 9


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


_NUMBER = re.compile(rb"[-+]?\d+(?:\.\d*)?")


def mutate(data: bytes, ops) -> bytes:
    """``data`` with each ``(op, a, b)`` of ``ops`` applied in turn: 0 flip a byte, 1 insert a
    byte, 2 delete bytes, 3 swap two lines, 4 duplicate a line, 5 cut a line, 6 truncate,
    7 replace a number by a hostile one, 8 insert a hostile statement."""
    for op, a, b in ops:
        op %= N_OPS
        n = len(data)
        if op == 0 and n:
            i = a % n
            data = data[:i] + bytes([data[i] ^ (1 + b % 255)]) + data[i + 1:]
        elif op == 1:
            i = a % (n + 1)
            data = data[:i] + bytes([b % 256]) + data[i:]
        elif op == 2 and n:
            i = a % n
            data = data[:i] + data[i + 1 + b % 8:]
        elif op in (3, 4, 5):
            lines = _lines(data)
            i, j = a % len(lines), b % len(lines)
            if op == 3:
                lines[i], lines[j] = lines[j], lines[i]
            elif op == 4:
                lines[i:i] = [lines[i]] * (1 + b % 3)
            else:
                del lines[i]
            data = b"\n".join(lines)
        elif op == 6 and n:
            data = data[:a % n]
        elif op == 7:
            nums = list(_NUMBER.finditer(data))
            if nums:
                m = nums[a % len(nums)]
                data = data[:m.start()] + HOSTILE_NUMBERS[b % len(HOSTILE_NUMBERS)] + data[m.end():]
        elif op == 8:
            lines = _lines(data)
            i = a % (len(lines) + 1)
            lines[i:i] = [HOSTILE_STATEMENTS[b % len(HOSTILE_STATEMENTS)]]
            data = b"\n".join(lines)
    return data


def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


class Worker:
    """tests/fuzz_worker.py in a process of its own (RLIMIT_AS of 2 GB), restarted after it dies
    or hangs. ``run(argv)`` is the worker's answer, or one with ``error`` saying how it died."""

    def __init__(self, timeout_s: float = TIMEOUT_S):
        self.timeout_s = timeout_s
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   # no forked children: the worker is what is under test (and its memory limit)
                   MPLBACKEND="Agg")
        self.proc = subprocess.Popen([sys.executable, str(WORKER)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
                                     preexec_fn=_limit_memory, cwd=str(ROOT))
        ready = self._answer(120.0)
        if not ready or not ready.get("ready"):
            raise RuntimeError(f"the fuzz worker did not start: {ready}")

    def _answer(self, timeout: float) -> dict | None:
        r, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not r:
            return None
        line = self.proc.stdout.readline()
        return json.loads(line) if line else None

    def stop(self) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            self.proc.stdin.close()
            self.proc.stdout.close()
            self.proc = None

    def run(self, argv: list[str]) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self.stop()
            self.start()
        try:
            self.proc.stdin.write((json.dumps({"argv": argv, "timeout_s": self.timeout_s}) + "\n").encode())
            self.proc.stdin.flush()
        except BrokenPipeError:
            pass
        # the worker's own alarm fires at timeout_s; this one catches a hang in C code
        ans = self._answer(self.timeout_s + 15.0)
        if ans is None:
            alive = self.proc.poll() is None
            status = self.proc.returncode
            self.stop()
            if alive:
                return {"rc": None, "stdout": "", "stderr": "", "error": "worker hung (killed)"}
            how = f"signal {signal.Signals(-status).name}" if status and status < 0 else f"status {status}"
            return {"rc": None, "stdout": "", "stderr": "", "error": f"worker died ({how})"}
        if ans.get("error") == "timeout":
            self.stop()  # the worker's state after an interrupted job is not to be trusted
        return ans


def contract_problems(ans: dict, argv: list[str], path: str, outdir: str | None = None) -> list[str]:
    """What is wrong with one command's run by the command-line contract (README): exit 0 or 2,
    no escaping exception, on 2 exactly one line ``pcbgantry: error: FILE...`` on stderr naming
    the input and nothing in OUTDIR, and `info --json` output strict JSON."""
    where = " ".join(argv[:1])
    if ans.get("error"):
        return [f"{where}: {ans['error'].strip().splitlines()[-1] if ans['error'] else ''}\n{ans['error']}"]
    rc = ans["rc"]
    problems = []
    if rc not in (0, 2):
        problems.append(f"{where}: exit {rc}; stderr {ans['stderr'][-2000:]!r}")
    if rc == 2:
        lines = ans["stderr"].strip("\n").split("\n")
        # the file by its path, or by its name where a message is about a move of the plan
        named = tuple(f"pcbgantry: error: {p}{sep}" for p in (path, os.path.basename(path)) for sep in ": ")
        if len(lines) != 1 or not lines[0].startswith(named):
            problems.append(f"{where}: exit 2 but stderr is not one 'pcbgantry: error: FILE...' "
                            f"line naming {path}: {ans['stderr'][-2000:]!r}")
        if outdir is not None and os.path.exists(outdir) and os.listdir(outdir):
            problems.append(f"{where}: exit 2 but {outdir} holds {os.listdir(outdir)}")
    if rc == 0 and "--json" in argv:
        def refuse(c):
            raise ValueError(f"not JSON: {c}")
        try:
            json.loads(ans["stdout"], parse_constant=refuse)
        except ValueError as e:
            problems.append(f"{where}: info --json printed what is not strict JSON: {e}")
    return problems


def check_mutant(worker: Worker, data: bytes, name: str, workdir: Path, pygerber: bool = False) -> list[str]:
    """Write ``data`` as ``workdir/name`` and run `info --json` and `plan -o OUTDIR` on it (and
    `info --gerber-backend pygerber` with ``pygerber``): the contract problems found."""
    workdir.mkdir(parents=True, exist_ok=True)
    path = str(workdir / name)
    Path(path).write_bytes(data)
    outdir = str(workdir / "out")
    shutil.rmtree(outdir, ignore_errors=True)
    problems = []
    runs = [(["info", "--json", "--quiet", path], None), (["plan", "--quiet", path, "-o", outdir], outdir)]
    if pygerber:
        runs.append((["info", "--json", "--quiet", "--gerber-backend", "pygerber", path], None))
    for argv, out in runs:
        problems += contract_problems(worker.run(argv), argv, path, out)
    shutil.rmtree(outdir, ignore_errors=True)
    return problems


# Small corpus files (tests/data/corpus) the mutants are made from: Gerber from several CAD
# tools, Excellon from several, G-code from FlatCAM and pcb2gcode
SEED_FILES = [
    "kroneum/kroneum-Edge.Cuts.gbr",  # KiCad 5
    "pcb2gcode-D1MiniGSR/D1MiniGSR-F_Cu.gbr",  # KiCad
    "pcb2gcode-multivibrator/multivibrator-B.Cu.gbr",  # KiCad, older
    "eagle-newer/copper_top.gbr",  # EAGLE 9
    "eagle-newer/profile.gbr",
    "diptrace/mainboard_BoardOutline.gbr",  # DipTrace
    "pcb-rnd/power-art.gko",  # pcb-rnd
    "kicad-older/chibi_2024-Edge.Cuts.gbr",
    "kroneum/kroneum-PTH.drl",  # Excellon: KiCad
    "eagle-newer/drills.xln",  # EAGLE
    "pcb-rnd/power-art.xln",  # pcb-rnd
    "allegro/ncdrill-1-4.drl",  # Allegro
    "geda/controller.plated-drill.cnc",  # gEDA
    "pcb2gcode-multivibrator/multivibrator.drl",
    "kroneum/holes.nc",  # G-code: FlatCAM
    "kroneum/cutout.nc",
    "pcb2gcode-D1MiniGSR/expected-drill.ngc",  # pcb2gcode
    "pcb2gcode-multivibrator/expected-outline.ngc",  # pcb2gcode, inches
    "arduino-shield/arduino-shield_outline.ngc",
]
