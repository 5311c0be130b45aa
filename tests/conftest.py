"""Shared test fixtures: where the real-world corpus lives (../shared/corpus beside the clone)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI runs the property tests on a fixed seed (the same examples every run, so a failure there can
# be reproduced); elsewhere every run draws new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI", "") not in ("", "0", "false"):
    settings.load_profile("ci")

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
CORPUS = Path(os.environ.get("PCBGANTRY_CORPUS", ROOT.parent / "shared" / "corpus"))


def corpus_file(rel: str) -> Path:
    """The corpus file at ``rel`` (relative to shared/corpus); skips the test when it is absent."""
    p = CORPUS / rel
    if not p.exists():
        pytest.skip(f"corpus file {rel} is absent from shared/corpus")
    return p


@pytest.fixture
def corpus():
    return corpus_file
