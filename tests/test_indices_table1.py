"""Table 1 in the project equals shared/paper/table1.csv; the indices follow their definitions."""
import csv
from pathlib import Path

import numpy as np
import pytest

from controller.indices import INDEX_NAMES, TABLE1, quality_indices

CSV = Path(__file__).resolve().parents[2] / "shared" / "paper" / "table1.csv"


@pytest.mark.skipif(not CSV.exists(), reason="shared/paper/table1.csv is not beside the checkout")
def test_table1_matches_the_article_csv():
    with CSV.open() as fh:
        for row in csv.DictReader(fh):
            j = int(row["joint"]) - 1
            for ctrl in ("pd", "mnn", "dhp"):
                assert getattr(TABLE1[ctrl], row["index"])[j] == pytest.approx(float(row[ctrl]), abs=0)


def test_indices_definitions():
    e = np.array([[0.1, -0.2, 0.0], [-0.3, 0.2, 0.0]])
    s = np.array([[1.0, 0.0, 2.0], [1.0, 0.0, -2.0]])
    qi = quality_indices(e, s)
    assert qi.e_max == pytest.approx((0.3, 0.2, 0.0))
    assert qi.e_rmse == pytest.approx((np.sqrt(0.05), 0.2, 0.0))
    assert qi.s_max == pytest.approx((1.0, 0.0, 2.0))
    assert qi.s_rmse == pytest.approx((1.0, 0.0, 2.0))
    assert set(qi.as_dict()) == set(INDEX_NAMES)


def test_indices_reject_bad_input():
    with pytest.raises(ValueError):
        quality_indices(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError):
        quality_indices(np.full((2, 3), np.nan), np.zeros((2, 3)))
