"""The store's pandas-free Arrow conversions (fjrun.arrow, fjrun.store_catalog.rows_table)
against pyarrow's and pandas' own."""

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from fjrun.arrow import from_numpy, from_values, last_of_each, strings, to_numpy
from fjrun.result import Columns
from fjrun.store_catalog import rows_table


def test_numeric_round_trip_and_offsets():
    rng = np.random.default_rng(1)
    for a in (rng.normal(size=17), rng.integers(-5, 5, size=9), np.zeros(0)):
        arr = from_numpy(a)
        assert arr.equals(pa.array(a))
        assert np.array_equal(to_numpy(arr), a)
        if a.size > 3:  # a sliced array keeps its offset
            assert np.array_equal(to_numpy(arr.slice(2, 3)), a[2:5])
    chunked = pa.chunked_array([pa.array([1.0, 2.0]), pa.array([3.0])])
    assert np.array_equal(to_numpy(chunked), [1.0, 2.0, 3.0])
    assert np.array_equal(to_numpy(pa.array([True, False, True]).slice(1)), [False, True])
    with pytest.raises(ValueError, match="nulls"):
        to_numpy(pa.array([1.0, None]))


def test_values_and_strings_match_pyarrow():
    cases = [(["a", None, "é", ""], str), ([1, None, 3], int), ([0.5, None], float),
             ([True, None, False], bool), ([None, None], None)]
    for values, kind in cases:
        got = from_values(values, kind)
        want = pa.array(values, type=pa.large_string() if kind is str else None)
        assert got.equals(want), (values, got, want)
    words = pa.array(["x", None, "yz", "ü"])
    assert strings(words) == ["x", None, "yz", "ü"]
    assert strings(words.slice(2)) == ["yz", "ü"]
    assert strings(pa.chunked_array([words, pa.array(["q"])])) == ["x", None, "yz", "ü", "q"]


def test_last_of_each_is_the_last_row_per_key_in_key_order():
    rng = np.random.default_rng(3)
    keys = [f"k{v}" for v in rng.integers(0, 30, size=400)]
    want = {}
    for i, k in enumerate(keys):
        want[k] = i
    got = last_of_each(pa.array(keys, type=pa.large_string()))
    assert got.tolist() == [want[k] for k in sorted(want)]
    assert last_of_each(pa.array([], type=pa.large_string())).size == 0


def test_rows_table_is_what_pandas_makes():
    rows = [
        {"run_id": "b", "itae": 1.0, "wall_time": float("nan"), "reason": "", "nfev": 3,
         "label": "x", "ok": True},
        {"run_id": "a", "itae": 2.0, "extra": 5.0, "reason": None, "nfev": 4, "label": None,
         "ok": False},
        {"run_id": "b", "itae": 7.0, "wall_time": 1.5, "reason": "r", "nfev": 5, "label": "é",
         "k": 2, "ok": True},
    ]
    df = pd.DataFrame(rows).drop_duplicates("run_id", keep="last")
    df = df.sort_values("run_id", kind="stable")
    want = pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata(None)
    got = rows_table(rows)
    assert got.schema.equals(want.schema), (got.schema, want.schema)
    assert got.equals(want)


def test_columns_read_like_the_dataframe():
    block = np.arange(12.0).reshape(3, 4)
    cols = Columns(["t", "e_1", "tau_1"], block)
    df = cols.to_pandas()
    assert list(df.columns) == cols.columns and len(cols) == 4
    for name in cols.columns:
        assert np.array_equal(df[name].to_numpy(), cols[name])
    assert np.array_equal(cols.take([0, 3])["e_1"], [4.0, 7.0])
    with pytest.raises(ValueError, match="duplicate"):
        Columns(["t", "t"], block[:2])
