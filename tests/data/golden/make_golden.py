"""Make the golden files in this folder from the CURRENT code (see README.md here).

    PYTHONPATH=. python tests/data/golden/make_golden.py        # from the repository root

The tests import the case definitions and the record functions from this file, so the inputs
and what is recorded of the output are the same in the generator and the tests; only the
recorded values come from the run that made the files.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path as FsPath

import numpy as np

HERE = FsPath(__file__).resolve().parent
ROOT = HERE.parents[2]
CORPUS = ROOT / "tests" / "data" / "corpus"
ORDER_FILE = HERE / "order_random.json"
CORPUS_FILE = HERE / "corpus_plans.json"
FULL_ORDER_MAX = 400  # cases with at most this many paths keep the whole order (others: a digest)


# -- inputs ---------------------------------------------------------------------------------------

def mixed_paths(rng, n, grid=False):
    """Drill hits, open paths, loops with and without their closing vertex; ``grid``: integer
    coordinates (many equal distances and gains)."""
    from pcbgantry.toolpath import Path

    paths = []
    for i in range(n):
        o = rng.integers(0, 60, 2) if grid else rng.random(2) * 60
        kind = i % 4
        if kind == 0:
            paths.append(Path(np.asarray(o, float).reshape(1, 2), "drill", f"hit {i}"))
        elif kind == 1:
            walk = o + (rng.integers(-3, 4, (int(rng.integers(2, 6)), 2)) if grid
                        else np.cumsum(rng.normal(size=(int(rng.integers(2, 6)), 2)), axis=0))
            paths.append(Path(np.asarray(walk, float), "print", f"p {i}"))
        else:
            t = np.linspace(0, 2 * np.pi, int(rng.integers(4, 30)), endpoint=False)
            ring = o + np.c_[np.cos(t), np.sin(t)] * (rng.integers(1, 4) if grid else rng.uniform(0.2, 5))
            if grid:
                ring = np.round(ring)
            pts = np.vstack([ring, ring[:1]]) if kind == 2 else ring  # (kind 3: no closing vertex)
            paths.append(Path(np.asarray(pts, float), "isolate", f"ring {i}", closed=True))
    return paths


def order_cases():
    """(name, paths, start, max_rounds) for the seeded order_paths goldens."""
    for seed in range(8):
        rng = np.random.default_rng(seed)
        n = [5, 60, 400, 2000][seed % 4]
        paths = mixed_paths(rng, n, grid=seed % 2 == 1)
        start = tuple(float(v) for v in rng.random(2) * 60)
        for rounds in (1, 3, 200):
            yield f"seed{seed}-n{n}-rounds{rounds}", paths, start, rounds
        for name, tiny in (("first1", paths[:1]), ("first2", paths[:2]), ("second2", paths[1:3])):
            yield f"seed{seed}-{name}", tiny, start, 200


# corpus jobs planned end to end (coverage off); the x/y travel is widened so every board fits
CORPUS_JOBS = {
    "arduino-shield+chibi": ["arduino-shield/arduino-shield-F_Cu.gbr", "arduino-shield/arduino-shield-B_Cu.gbr",
                             "arduino-shield/arduino-shield-Edge_Cuts.gbr", "arduino-shield/arduino-shield.drl",
                             "kicad-older/chibi_2024-F.Cu.gbr"],
    "eagle-newer-top": ["eagle-newer/copper_top.gbr"],
}
CORPUS_MODES = ("print", "isolate")


def corpus_machine():
    from pcbgantry.machine import default_machine, from_dict

    return from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                     base=default_machine())


def run_corpus_job(name, mode):
    from pcbgantry.pipeline.plan import PlanOptions, run_plan

    return run_plan([str(CORPUS / f) for f in CORPUS_JOBS[name]], corpus_machine(),
                    PlanOptions(mode=mode, coverage="off"))


# -- what is recorded -----------------------------------------------------------------------------

def paths_digest(paths):
    """sha256 of every path's source, op, closed flag and coordinates (as float64), in order."""
    h = hashlib.sha256()
    for p in paths:
        h.update(f"{p.source}\0{p.op}\0{int(bool(p.closed))}\0".encode())
        h.update(np.ascontiguousarray(np.asarray(p.coords, dtype=np.float64)).tobytes())
    return h.hexdigest()


def order_and_turn(inp, out):
    """For each output path: its index in ``inp`` and how it is entered: 0 as given, -1 reversed
    (open path), r > 0 rotated to start at distinct vertex r (closed loop). Needs unique sources."""
    at = {p.source: i for i, p in enumerate(inp)}
    order, turn = [], []
    for p in out:
        i = at[p.source]
        c, o = np.asarray(p.coords, float), np.asarray(inp[i].coords, float)
        if inp[i].closed and len(o) > 2:
            m = len(o) - int(np.array_equal(o[0], o[-1]))
            r = next(r for r in range(m) if np.array_equal(c[:m], np.roll(o[:m], -r, axis=0)))
        else:
            r = 0 if np.array_equal(c, o) else -1
        order.append(i)
        turn.append(r)
    return order, turn


STAT_KEYS = ("n_paths", "travel_before_mm", "travel_nn_mm", "travel_after_mm", "two_opt_rounds", "two_opt_moves")


def order_record(paths, start, rounds):
    from pcbgantry.toolpath import order_paths

    out, st = order_paths(paths, start, time_budget_s=float("inf"), max_rounds=rounds)
    order, turn = order_and_turn(paths, out)
    rec = {"input_digest": paths_digest(paths), "stats": {k: st[k] for k in STAT_KEYS},
           "output_digest": paths_digest(out)}
    if len(paths) <= FULL_ORDER_MAX:
        rec["order"], rec["turn"] = order, turn
    else:
        rec["order_digest"] = hashlib.sha256(np.array([order, turn], dtype=np.int64).tobytes()).hexdigest()
    return rec


def moves_digest(mv, rows=slice(None)):
    """sha256 of a move table's rows: start, end, feed (on the 1e-9 grid, as run_plan leaves them),
    kind and source index."""
    h = hashlib.sha256()
    for a in (mv.start[rows], mv.end[rows], mv.feed[rows]):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mv.kind[rows], dtype=np.int8).tobytes())
    h.update(np.ascontiguousarray(mv.source[rows], dtype=np.int64).tobytes())
    return h.hexdigest()


def job_record(job):
    from pcbgantry.motion.moves import KIND_NAMES

    layers = []
    for lj in job.layers:
        rows = slice(lj.first_move, lj.first_move + lj.n_moves)
        kinds = np.bincount(job.moves.kind[rows], minlength=len(KIND_NAMES))
        layers.append({"file": FsPath(lj.source.path).name, "op": lj.op, "n_paths": lj.n_paths,
                       "travel": {k: lj.travel[k] for k in STAT_KEYS},
                       "first_move": lj.first_move, "n_moves": lj.n_moves,
                       "kinds": {KIND_NAMES[k]: int(c) for k, c in enumerate(kinds) if c},
                       "moves_digest": moves_digest(job.moves, rows)})
    return {"n_moves": len(job.moves), "moves_digest": moves_digest(job.moves), "layers": layers}


def main():
    order = {name: order_record(paths, start, rounds) for name, paths, start, rounds in order_cases()}
    # one case a line (the orders are long lists of small ints)
    ORDER_FILE.write_text("{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(v, sort_keys=True, separators=(',', ':'))}"
                                              for k, v in order.items()) + "\n}\n")
    corpus = {f"{name}/{mode}": job_record(run_corpus_job(name, mode)) for name in CORPUS_JOBS for mode in CORPUS_MODES}
    CORPUS_FILE.write_text(json.dumps(corpus, indent=1, sort_keys=True) + "\n")
    for f in (ORDER_FILE, CORPUS_FILE):
        print(f"{f.relative_to(ROOT)}: {f.stat().st_size} bytes", file=sys.stderr)


if __name__ == "__main__":
    main()
