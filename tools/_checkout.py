"""Imported first by every tool here: puts this checkout ahead of any installed pcbgantry on
sys.path, so a benchmark measures the code beside it, not a copy pip installed earlier."""

import os
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))
if sys.path[:1] != [ROOT]:
    sys.path.insert(0, ROOT)
