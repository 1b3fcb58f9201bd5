"""fusion.offline.json_rows: the numbers are the ones C's correctly rounded ``%.9g`` gives, whatever the float."""

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fusion.offline.json_rows import json_rows, nine_digits

FINITE = st.floats(allow_nan=False, allow_infinity=False)


def _reference(values) -> list[float]:
    return [float(b"%.9g" % v) for v in np.asarray(values, dtype=float).ravel().tolist()]


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(0, 60), elements=FINITE))
def test_nine_digits_is_the_correctly_rounded_decimal(x):
    """Any finite double, subnormals and the extremes included."""
    assert nine_digits(x).tolist() == _reference(x)


def test_ties_and_powers_of_ten_round_as_c_does():
    """Exact ties at the ninth digit (half to even in C), values a hair either side of a power of ten,
    and scaled values within a rounding of a tie."""
    ties = np.array([123456789.5, 123456788.5, 1.234567885, 0.1234567895, 2.5e-7, 999999999.5, 9.999999995])
    near = np.array([np.nextafter(10.0**k, 0.0) for k in range(-20, 25)] + [10.0**k for k in range(-20, 25)])
    rng = np.random.default_rng(5)
    scaled = (rng.integers(10**8, 10**9, 2000) + 0.5) * 10.0 ** rng.integers(-12, 12, 2000).astype(float)
    for x in (ties, near, scaled, -scaled):
        assert nine_digits(x).tolist() == _reference(x)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 40).flatmap(lambda n: st.tuples(
    arrays(np.float64, (n, 3), elements=st.floats(width=64)), arrays(np.float64, n, elements=st.floats(width=64)))))
def test_rows_parse_back_to_the_values_with_non_numbers_left_out(columns):
    vec, nis = columns
    rows = json_rows(("v_%_mps", "nis"), [vec, nis])
    assert len(rows) == len(nis)
    for row, v, s in zip(rows, vec, nis, strict=True):
        back = json.loads(row)
        expected = {}
        if np.isfinite(v).all():
            expected["v_%_mps"] = _reference(v)
        if np.isfinite(s):
            expected["nis"] = _reference([s])[0]
        assert back == expected and list(back) == list(expected)


def test_no_rows_and_no_columns():
    assert json_rows(("a",), [np.empty(0)]) == []
    assert json_rows((), []) == []
    assert json_rows(("a",), [np.empty((2, 0))]) == [b'{"a":[]}', b'{"a":[]}']
