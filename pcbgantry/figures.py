"""The figures of `plan` (preview.png, profile.png) and the worker that draws them.

Light to import: the command line imports this module and forks the figures worker
(``start_worker``) before numpy, shapely or the rest of the package are imported, so the
worker's imports (matplotlib's 0.6 s) overlap the main process's own from the start. Every
import is inside the function that needs it; functions sent to the worker are pickled by name.
"""

from __future__ import annotations


def start_worker():
    """The figures worker: a first lane that imports matplotlib (``worker_imports``), then
    forks a second that warms text and Agg (``warm_figures``) while the first takes calls."""
    from .parallel import Worker

    return Worker(warm=worker_imports, lanes=2, warm_others=warm_figures)


def import_for_figures() -> None:
    """Import matplotlib (with Agg) before work is forked off to draw: a child that imports it
    itself spends most of a second on that. (Not pyplot: the figures are plain Figures.)"""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401


def worker_imports() -> None:
    """import_for_figures in a figures worker, a process of its own, which draws no 3D axes:
    there matplotlib.projections' import of mpl_toolkits.mplot3d (a tenth of the import's
    0.6 s) is left out (matplotlib then only warns that 3D is not available)."""
    import sys
    import warnings

    sys.modules.setdefault("mpl_toolkits.mplot3d", None)  # None: "import" raises ImportError
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Unable to import Axes3D")
        import_for_figures()
    # and what the calls it will get need (forked early, it inherits none of this)
    from .report import preview, profile_plot  # noqa: F401
    from .toolpath import printing  # noqa: F401


def warm_figures() -> None:
    """What a figures worker does while it waits: import matplotlib and draw the preview once on
    a tiny job (fonts, text and Agg are set up on first use, which costs as much again as a
    drawing)."""
    import_for_figures()
    import numpy as np
    import shapely

    from .machine import default_machine
    from .movetable import PLUNGE, PRINT, RETRACT, TRAVEL, Moves
    from .planner import plan_moves
    from .report.preview import PreviewData

    start = np.array([[0, 0, 12], [5, 5, 12], [5, 5, 10], [15, 5, 10.0]])
    end = np.array([[5, 5, 12], [5, 5, 10], [15, 5, 10], [15, 5, 12.0]])
    kind = np.array([TRAVEL, PLUNGE, PRINT, RETRACT], dtype=np.int8)
    n = len(kind)
    moves = Moves(start, end, kind, np.full(n, 20.0), np.zeros(n, np.int32), np.full(n, np.inf), np.zeros(n),
                  ["warm"])
    plan = plan_moves(moves, default_machine())
    copper = [("copper_top", shapely.box(4, 4, 16, 6))]
    preview_png(PreviewData(copper, start, end, kind, np.asarray(plan.v_peak), "warm"))
    # not profile.png: its warm drawing (0.3 s) costs more than it saves the real one (0.18 s)


def preview_png(data) -> bytes:
    from .outputs import figure_png
    from .report.preview import preview_figure

    return figure_png(preview_figure(data), tight=False)


def profile_png(plan) -> bytes | None:
    """profile.png of the showcase move; ``plan`` may be just that move (``Plan.take``)."""
    from .outputs import figure_png
    from .report.profile_plot import profile_figure

    fig = profile_figure(plan, showcase_move(plan), None)
    return None if fig is None else figure_png(fig, tight=False)


def showcase_move(plan) -> int:
    """The move whose profile profile.png shows: the longest one that accelerates and decelerates
    (so the paper's three regions are there), else the longest."""
    import numpy as np

    L = np.asarray(plan.length)
    full = (plan.profile.t_accel > 0) & (plan.profile.t_decel > 0)
    if full.any():
        return int(np.flatnonzero(full)[np.argmax(L[full])])
    return int(np.argmax(L))
