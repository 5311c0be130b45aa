"""Time the Gerber reader (both backends) on corpus files; wall and CPU time, best of N.

    python tools/bench_gerber.py [FILE ...] [--backend gerbonara|pygerber|both] [--repeat N]

Without files it times kicad-older/chibi_2024-F.Cu.gbr from ../shared/corpus (7,373 objects).
CPU time is the process's own, so it is the fairer figure on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("PCBGANTRY_CORPUS", ROOT.parent / "shared" / "corpus"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="*")
    ap.add_argument("--backend", default="both", choices=["gerbonara", "pygerber", "both"])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from pcbgantry.board.gerber import read_gerber

    files = args.files or [str(CORPUS / "kicad-older" / "chibi_2024-F.Cu.gbr")]
    backends = ["gerbonara", "pygerber"] if args.backend == "both" else [args.backend]
    for f in files:
        for be in backends:
            read_gerber(f, backend=be)  # warm imports and grammar
            wall, cpu = [], []
            for _ in range(args.repeat if be == "gerbonara" else 1):
                w, c = time.perf_counter(), time.process_time()
                layer = read_gerber(f, backend=be)
                wall.append(time.perf_counter() - w)
                cpu.append(time.process_time() - c)
            n = layer.n_draws + layer.n_flashes + layer.n_regions
            print(f"{Path(f).name:32s} {be:9s} objects {n:6d}  dark {layer.dark.area:11.3f} mm^2  "
                  f"wall {min(wall):6.3f} s  cpu {min(cpu):6.3f} s")


if __name__ == "__main__":
    main()
