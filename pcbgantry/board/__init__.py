"""Board-file readers: one ``read`` for Gerber, Excellon and G-code, the kind found from content.

Gerber and Excellon give a ``Layer`` (mm, see ``layer.py``) with its role set (copper_top,
copper_bottom, outline, drill, other); G-code gives a ``program.Program``.
"""

from __future__ import annotations

from .detect import detect_kind, detect_role
from .inputs import read
from .layer import KINDS, ROLES, Draws, Holes, Layer, Slots

__all__ = ["read", "detect_kind", "detect_role", "Layer", "Draws", "Holes", "Slots", "KINDS", "ROLES"]
