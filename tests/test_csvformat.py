"""csvformat against Python's own formatting (f"{x:.{d}f}") on random and awkward numbers."""

import io

import numpy as np
import pytest

from pcbgantry.csvformat import format_rows, write_csv


def reference(columns, decimals, trim):
    def one(x, d):
        s = f"{x:.{d}f}"
        return s.rstrip("0").rstrip(".") if trim and d > 0 and "." in s else s
    return "".join(",".join(one(x, d) for x, d in zip(row, decimals)) + "\n"
                   for row in zip(*[np.asarray(c).tolist() for c in columns]))


def awkward(rng, n):
    k = rng.integers(-10**7, 10**7, n)
    return [
        rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n),     # every magnitude, both signs
        (k + 0.5) / 1000.0,                                           # ties at 3 decimals, in binary
        (k + 0.5) / 10.0 ** rng.integers(0, 7, n),                    # ties at other places
        np.r_[[0.0015, 0.0025, -0.0015, 2.5, 0.5, 1.5, -0.0, 0.0, 1e-300, -1e-300],
              rng.standard_normal(n - 10) * 1e-5],                    # rounding edges, signed zeros
        np.r_[[np.nan, np.inf, -np.inf, 1e17, -1e300, 2.0 ** 48 / 1e3, 9.999999999e11, 0.9995, -0.9995, 99.9995],
              rng.standard_normal(n - 10) * 1e12],                    # non-finite, huge, carries
        k / 400.0,                                                    # a sample clock
        np.zeros(n),
        rng.integers(-10**6, 10**6, n),                               # integers
    ]


@pytest.mark.parametrize("trim", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_matches_python_formatting(seed, trim):
    rng = np.random.default_rng(seed)
    cols = awkward(rng, 20000)
    decimals = [3, 3, 4, 4, 3, 6, 2, 0]
    assert format_rows(cols, decimals, trim).decode() == reference(cols, decimals, trim)


@pytest.mark.parametrize("d", range(0, 10))
def test_every_decimal_count(d):
    rng = np.random.default_rng(d)
    x = np.r_[rng.standard_normal(5000) * 10.0 ** rng.uniform(-d - 2, 6, 5000),
              (rng.integers(-10**6, 10**6, 2000) + 0.5) / 10.0 ** d]
    for trim in (False, True):
        assert format_rows([x], [d], trim).decode() == reference([x], [d], trim)


def test_write_csv_blocks_and_header():
    rng = np.random.default_rng(3)
    cols = [rng.standard_normal(1001), rng.standard_normal(1001) * 100]
    fh = io.BytesIO()
    write_csv(fh, ["a", "b"], cols, [3, 1], rows_per_block=97)
    assert fh.getvalue().decode() == "a,b\n" + reference(cols, [3, 1], False)
    fh = io.BytesIO()
    write_csv(fh, ["a"], [np.zeros(0)], [3])
    assert fh.getvalue() == b"a\n"


def test_mismatched_columns_are_errors():
    with pytest.raises(ValueError):
        format_rows([np.zeros(3)], [3, 3])
    with pytest.raises(ValueError):
        format_rows([np.zeros(3), np.zeros(4)], [3, 3])
