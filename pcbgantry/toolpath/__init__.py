"""Toolpaths: a board Layer to ordered Paths (pen printing, isolation milling, drilling, outline)."""

from .coverage import measure_coverage
from .drill import board_shape, drill_paths, outline_paths
from .isolate import isolation_paths
from .order import order_paths, travel_mm
from .paths import OPS, Path, Toolpaths, total_length
from .printing import print_paths

__all__ = [
    "OPS", "Path", "Toolpaths", "board_shape", "drill_paths", "isolation_paths", "measure_coverage",
    "order_paths", "outline_paths", "print_paths", "total_length", "travel_mm",
]
