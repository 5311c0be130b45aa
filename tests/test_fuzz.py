"""Mutants of real board files never break the command-line contract (README, issue 12).

Small corpus files (Gerber from KiCad, EAGLE, DipTrace, pcb-rnd; Excellon from KiCad, EAGLE,
pcb-rnd, Allegro, gEDA; G-code from FlatCAM and pcb2gcode) are mutated by hypothesis with the
operators of tests/fuzz_harness.py (byte flips, inserts and deletes, line swaps, duplicates and
cuts, truncation, a number replaced by a hostile one, a hostile statement inserted), and each
mutant goes through `info --json` and `plan -o OUTDIR` (a Gerber one sometimes through pygerber
too) in one long-lived worker process with a 2 GB address-space limit and a 20 s alarm. Exit 0 or
2, never an exception; on 2 one line `pcbgantry: error: FILE...` and nothing in OUTDIR; strict
JSON from `info --json`. A worker that dies or hangs is a failure, and is restarted.

The quick test tries 40 mutants, the slow one 360 more (about 0.3 s each). A larger campaign:
`python tools/fuzz_campaign.py 3000`.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzz_harness as fh
from conftest import corpus_file

SEEDS = {rel: corpus_file(rel).read_bytes() for rel in fh.SEED_FILES}

mutations = st.lists(st.tuples(st.integers(0, fh.N_OPS - 1), st.integers(0, 2**30), st.integers(0, 2**30)),
                     min_size=1, max_size=4)


@pytest.fixture(scope="module")
def worker():
    w = fh.Worker()
    yield w
    w.stop()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _check(worker, workdir, rel, ops, pygerber):
    mutant = fh.mutate(SEEDS[rel], ops)
    problems = fh.check_mutant(worker, mutant, rel.rsplit("/", 1)[-1], workdir / "m",
                               pygerber=pygerber and rel.endswith(".gbr"))
    assert not problems, f"{rel} mutated by {ops}:\n" + "\n".join(problems)


_settings = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@settings(max_examples=40, **_settings)
@given(rel=st.sampled_from(fh.SEED_FILES), ops=mutations, pygerber=st.booleans())
def test_mutants_keep_the_contract(worker, workdir, rel, ops, pygerber):
    _check(worker, workdir, rel, ops, pygerber)


@pytest.mark.slow
@settings(max_examples=360, **_settings)
@given(rel=st.sampled_from(fh.SEED_FILES), ops=mutations, pygerber=st.booleans())
def test_many_mutants_keep_the_contract(worker, workdir, rel, ops, pygerber):
    _check(worker, workdir, rel, ops, pygerber)


def test_the_seeds_themselves_plan(worker, workdir):
    # the unmutated files read and plan (exit 0): the mutants start from working inputs
    for rel, data in SEEDS.items():
        assert fh.check_mutant(worker, data, rel.rsplit("/", 1)[-1], workdir / "s") == [], rel


def test_the_check_sees_broken_contracts(tmp_path):
    path = str(tmp_path / "a.gbr")
    ok = {"rc": 2, "stdout": "", "stderr": f"pcbgantry: error: {path}:3: bad\n", "error": None}
    assert fh.contract_problems(ok, ["info", path], path) == []
    assert fh.contract_problems(dict(ok, error="Traceback ...\nZeroDivisionError: x"), ["info", path], path)
    assert fh.contract_problems(dict(ok, rc=1), ["info", path], path)
    assert fh.contract_problems(dict(ok, stderr=ok["stderr"] * 2), ["info", path], path)
    assert fh.contract_problems(dict(ok, stderr="pcbgantry: error: other.gbr:3: bad\n"), ["info", path], path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "moves.csv").write_text("x")
    assert fh.contract_problems(ok, ["plan", path], path, str(tmp_path / "out"))
    js = {"rc": 0, "stdout": '[{"a": Infinity}]', "stderr": "", "error": None}
    assert fh.contract_problems(js, ["info", "--json", path], path)
    assert fh.contract_problems(dict(js, stdout='[{"a": 1e300}]'), ["info", "--json", path], path) == []


def test_the_worker_bounds_memory_and_time():
    # a job that would take more than the address-space limit fails in the worker, not here; a
    # job that runs too long is cut at the alarm; the worker then takes jobs again
    w = fh.Worker(timeout_s=2.0)
    try:
        ans = w.run(["machine", "show", "--json"])
        assert ans["rc"] == 0 and ans["error"] is None
        assert "MemoryError" in w.run(["__allocate__", str(3 * 1024**3)])["error"]
        assert w.run(["__sleep__", "10"])["error"] == "timeout"
        assert w.run(["machine", "show", "--json"])["rc"] == 0
    finally:
        w.stop()
