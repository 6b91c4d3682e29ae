"""Exercise tables: the lab's format, CSV with a header, and bad tables named by row and column."""

from __future__ import annotations

import numpy as np
import pytest

from controlcore.profiles import FORCE_COLUMNS, TableError, parse_table
from controlcore.tables import LAB_TABLES, lab_table, read_table


def test_lab_files_read_as_tables(lab_dir):
    t1 = read_table(lab_dir / "ref_cart_TRR15_CF1_VS1.txt")
    assert t1.shape == (4755, 4)
    assert t1[0].tolist() == [0.038310, 0.640040, 0.114319, 0.063530]
    force = read_table(lab_dir / "ref_Fent_TE0_CF1_VFS1.txt", ("fx", "fz", "m_theta", "m_psi"))
    assert force.shape == (8001, 4) and not force.any()


@pytest.mark.parametrize("key", sorted(LAB_TABLES))
def test_shipped_tables_are_the_lab_files(lab_dir, key):
    assert np.array_equal(lab_table(key), np.loadtxt(lab_dir / f"{LAB_TABLES[key]}.txt"))


def test_time_column_must_step_by_the_period():
    text = "t,xm,zm,theta,psi\n0,0.05,0.7,0.1,0\n0.01,0.05,0.7,0.1,0\n0.03,0.05,0.7,0.1,0\n"
    assert parse_table(text).shape == (3, 4)  # no period stated: the time column is not checked
    with pytest.raises(TableError, match=r"row 4 column time steps by 0\.02 s where the period is 0\.01 s"):
        parse_table(text, dt_s=0.01)
    good = "time,xm,zm,theta,psi\n" + "".join(f"{k * 0.02:.2f},0.05,0.7,0.1,0\n" for k in range(5))
    assert parse_table(good, dt_s=0.02).shape == (5, 4)
    with pytest.raises(TableError, match="row 3 column time"):
        parse_table(good, dt_s=0.01)


def test_force_tables_have_their_own_columns():
    f = parse_table("f_xm,f_zm,m_theta,m_psi\n1,2,3,4\n", FORCE_COLUMNS)
    assert f.tolist() == [[1.0, 2.0, 3.0, 4.0]]
    with pytest.raises(TableError, match="no column 'm_psi'"):
        parse_table("f_xm,f_zm,m_theta\n1,2,3\n", FORCE_COLUMNS)


def test_csv_with_header_in_any_column_order():
    t = parse_table("time,psi,theta,zm,xm\n0,0.1,0.2,0.7,0.05\n0.01,0.11,0.2,0.7,0.05\n")
    assert t.tolist() == [[0.05, 0.7, 0.2, 0.1], [0.05, 0.7, 0.2, 0.11]]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("\n\n", "empty"),
        ("xm,zm,theta\n1,2,3\n", "no column 'psi'"),
        ("xm,zm,theta,psi\n", "no rows"),
        ("0.05 0.73 0.07\n", "row 1 has 3 columns"),
        ("0.05 0.73 0.07 0.0\n0.05 0.73 0.07 0.0 9\n", "row 2 has 5 columns"),
        ("0.05 0.73 0.07 0.0\n0.05 zero 0.07 0.0\n", "row 2 column zm is not a number"),
        ("0.05 0.73 nan 0.0\n", "row 1 column theta is not finite"),
        ("0.05 0.73 0.07 -inf\n", "row 1 column psi is not finite"),
    ],
)
def test_bad_tables_are_named(text, message):
    with pytest.raises(TableError, match=message):
        parse_table(text)


def test_binary_garbage_and_missing_files(tmp_path):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 64)
    with pytest.raises(TableError, match="not a text table"):
        read_table(junk)
    with pytest.raises(TableError, match="no such file"):
        read_table(tmp_path / "missing.txt")
