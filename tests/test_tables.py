"""The tables harness: ``benchmarks/tables.py --quick`` runs end to end and writes every table."""

import gzip
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@pytest.mark.slow
def test_quick_harness_writes_every_table(tmp_path):
    from benchmarks.tables import METHODS, NOT_FOR, SETS, main

    assert main(["--quick", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "tables.md").read_text()
    for title in ("Table I", "Table II", "Table III", "Table IV"):
        assert f"## {title}" in md
    res = json.loads((tmp_path / "tables.json").read_text())
    assert res["n_scenes"] == 20 and not res["fit_errors"], res["fit_errors"]
    for k in SETS:
        assert set(res["sets"][k]) == set(METHODS) - set(NOT_FOR.get(k, ()))
        for m, s in res["sets"][k].items():
            assert s["n"] == 20
            assert 0.0 <= s["raw_success"] <= 1.0 and 0.0 <= s["certified_success"] <= 1.0
            n_raw_fail = sum(s["raw_failures"].values())
            assert n_raw_fail == round((1 - s["raw_success"]) * 20)
    for m in METHODS:  # every method appears in the markdown tables
        assert f"| {m} |" in md
    assert set(res["table_iii"]) == {"rectangle", "avoid", "chair"}
    assert res["table_iv"]["rows"]
    rows = gzip.decompress((tmp_path / "tables_records.csv.gz").read_bytes()).decode().splitlines()
    assert len(rows) == 1 + 20 * sum(len(set(METHODS) - set(NOT_FOR.get(k, ()))) for k in SETS)
    assert "What the certified motion does" in md
    for k in SETS:  # certified plans carry their executed-path figures
        for m, s in res["sets"][k].items():
            assert s["certified_success"] == 0 or s["executed_path"], (k, m)
    for f in res["figures"]:
        assert (tmp_path / f).stat().st_size > 10_000
