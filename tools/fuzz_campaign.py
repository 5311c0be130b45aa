"""A fuzz campaign: random mutants of the small corpus files through `info` and `plan`, each in
the fuzz worker (2 GB address space, 20 s), printing every contract problem with the mutation
that caused it. The property test (tests/test_fuzz.py) runs the same operators on fewer mutants.

    python tools/fuzz_campaign.py N [SEED] > campaign.log
"""

from __future__ import annotations

import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import fuzz_harness as fh  # noqa: E402


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    rnd = random.Random(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    corpus = fh.ROOT / "tests" / "data" / "corpus"
    seeds = [(rel, (corpus / rel).read_bytes()) for rel in fh.SEED_FILES]
    worker = fh.Worker()
    found = 0
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(n):
            rel, data = rnd.choice(seeds)
            ops = [(rnd.randrange(fh.N_OPS), rnd.randrange(1 << 30), rnd.randrange(1 << 30))
                   for _ in range(rnd.randint(1, 4))]
            mutant = fh.mutate(data, ops)
            pyg = rel.endswith(".gbr") and rnd.random() < 0.25
            problems = fh.check_mutant(worker, mutant, Path(rel).name, Path(tmp) / "m", pygerber=pyg)
            if problems:
                found += 1
                print(f"=== mutant {k}: {rel} ops={ops} pygerber={pyg}", flush=True)
                for p in problems:
                    print(p, flush=True)
            if k % 50 == 0:
                print(f"--- {k} mutants, {found} with problems, {time.time() - t0:.0f} s", flush=True)
    worker.stop()
    print(f"--- done: {n} mutants, {found} with problems, {time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
