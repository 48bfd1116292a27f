"""The tables harness: ``benchmarks/tables.py --quick`` runs end to end and writes every table; the
protocols' plan of work, the summaries and the generated paragraphs on constructed records."""

import csv
import gzip
import io
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@pytest.mark.slow
def test_quick_harness_writes_every_table(tmp_path):
    from benchmarks.tables import METHODS, NOT_FOR, PROTOCOLS, SETS, main, plan_units

    n = 10  # test scenes per set (the quick run's 20 would double the test's time, two protocols evaluated)
    assert main(["--quick", "--scenes", str(n), "--out", str(tmp_path)]) == 0
    md = (tmp_path / "tables.md").read_text()
    for title in ("Table I", "Table II", "Rectangle", "Table III", "Table IV"):
        assert f"## {title}" in md
    res = json.loads((tmp_path / "tables.json").read_text())
    assert res["n_scenes"] == n and not res["fit_errors"], res["fit_errors"]
    assert res["protocols"] == list(PROTOCOLS)
    for k in SETS:
        assert set(res["sets"][k]) == set(METHODS) - set(NOT_FOR.get(k, ()))
        for m, byp in res["sets"][k].items():
            assert set(byp) == set(PROTOCOLS)
            for p, s in byp.items():
                assert s["n"] == n and s["protocol"] in (p, "both")
                assert 0.0 <= s["raw_success"] <= 1.0 and 0.0 <= s["certified_success"] <= 1.0
                n_raw_fail = sum(s["raw_failures"].values())
                assert n_raw_fail == round((1 - s["raw_success"]) * n)
                assert s["certified_success"] == 0 or s["executed_path"], (k, m)  # executed-path figures
                assert s["raw_path"] or s["raw_failures"].get("generate") == n  # raw-path figures
    for m in METHODS:  # every method appears in the markdown tables
        assert f"| {m} |" in md or f"| {m} * |" in md
    for col in ("raw: paper protocol", "raw: via protocol", "certified: paper protocol", "certified: via protocol",
                "raw: both protocols", "nudge mm", "executed edge_mm", "raw edge_mm"):
        assert col in md, col
    assert md.count(f"({n} scenes; sampling noise") == len(SETS)  # a paragraph under each set's table
    assert set(res["table_iii"]) == {"rectangle", "avoid", "chair"}
    assert res["table_iv"]["rows"]
    # GAMP refitted per protocol where they differ; the protocol-free methods evaluated once
    for k in ("avoid/high", "avoid/low", "chair/high"):
        assert {f"{k}:GAMP@paper", f"{k}:GAMP@via"} <= set(res["fit_seconds"]), res["fit_seconds"]
    data = gzip.decompress((tmp_path / "tables_records.csv.gz").read_bytes()).decode()
    rows = list(csv.DictReader(io.StringIO(data)))
    _, evals = plan_units(list(SETS), list(METHODS), list(PROTOCOLS))
    assert len(rows) == n * len(evals)
    assert {(r["set"], r["method"], r["protocol"]) for r in rows} == {(k, u.split("@")[0], p) for k, u, p in evals}
    assert {r["protocol"] for r in rows if r["method"] in ("EditMP", "DMP", "RRTConnect")} == {"both"}
    for f in res["figures"]:
        assert (tmp_path / f).stat().st_size > 10_000


# ----------------------------------------------------------------------------- protocols (fast: no fitting)
def test_plan_units_refit_gamp_per_protocol_and_evaluate_the_protocol_free_methods_once():
    from benchmarks.tables import METHODS, NOT_FOR, PROTOCOLS, SETS, plan_units

    fits, evals = plan_units(list(SETS), list(METHODS), list(PROTOCOLS))
    assert len(set(evals)) == len(evals) and len({f[:2] for f in fits}) == len(fits)  # nothing twice
    for k in SETS:
        fk = {(label, m, p) for kk, label, m, p in fits if kk == k}
        ek = {(label, p) for kk, label, p in evals if kk == k}
        assert not {m for _, m, _ in fk} & set(NOT_FOR.get(k, {}))
        if k == "rectangle/high":  # the protocols agree: everything once
            assert {"DMP", "RRTConnect"} <= set(NOT_FOR[k])
            assert all(p is None for _, _, p in fk) and all(p == "both" for _, p in ek)
            continue
        assert {("GAMP@paper", "GAMP", "paper"), ("GAMP@via", "GAMP", "via")} <= fk  # refitted per protocol
        assert {("GAMP@paper", "paper"), ("GAMP@via", "via")} <= ek
        for m in ("ProMP", "AdaptProMP", "KMP"):  # fitted once, evaluated under each
            assert (m, m, None) in fk and {(m, "paper"), (m, "via")} <= ek
        for m in ("EditMP", "DMP", "RRTConnect"):  # not re-evaluated
            assert (m, m, None) in fk and [p for label, p in ek if label == m] == ["both"]
    fits, evals = plan_units(["avoid/high"], ["GAMP", "ProMP", "DMP"], ["paper"])
    assert [f[1:] for f in fits] == [("GAMP@paper", "GAMP", "paper"), ("ProMP", "ProMP", None), ("DMP", "DMP", None)]
    assert [e[1:] for e in evals] == [("GAMP@paper", "paper"), ("ProMP", "paper"), ("DMP", "both")]


def _fake_records(spec: dict, n: int, rng) -> list:
    """Records of the harness's form with raw shares and timings given by spec (made up, for the markdown only)."""
    from benchmarks.tables import PATH_FIGURES, SCENE_SEED, SETS

    out = []
    for (k, m, p), (share, plan_ms, nudge) in spec.items():
        for i in range(n):
            raw = i < round(share * n)
            r = {"set": k, "method": m, "protocol": p, "seed": SCENE_SEED + i, "raw": raw,
                 "raw_reason": "" if raw else "collision_free", "gen_ms": float(rng.uniform(5, 20)),
                 "certified": True, "cert_stage": "", "cert_reason": "", "min_clearance_mm": 5.0,
                 "plan_ms": plan_ms * float(rng.uniform(0.9, 1.1)), "nudge_mm": nudge * float(rng.uniform(0.5, 1.5)),
                 "duration_s": float(rng.uniform(2.5, 3.5)), "eval_ms": float(rng.uniform(50, 150))}
            r.update({f"path_{f}": float(rng.uniform(0, 1e-5)) for f in PATH_FIGURES[SETS[k][0]]})
            r.update({f"rawpath_{f}": float(rng.uniform(0, 5)) for f in PATH_FIGURES[SETS[k][0]]})
            out.append(r)
    return out


def test_markdown_shows_both_protocols_and_says_where_editmp_does_not_lead(tmp_path, rng):
    from benchmarks.tables import describe, summarise, write_markdown

    spec = {("avoid/high", "EditMP", "both"): (0.9, 100.0, 1.0),
            ("avoid/high", "ProMP", "paper"): (0.1, 140.0, 20.0), ("avoid/high", "ProMP", "via"): (0.8, 130.0, 5.0),
            ("avoid/high", "AdaptProMP", "paper"): (0.6, 210.0, 3.0),
            ("avoid/high", "AdaptProMP", "via"): (1.0, 50.0, 2.0),  # ahead of EditMP on raw success and time
            ("avoid/high", "DMP", "both"): (0.3, 150.0, 30.0),
            ("rectangle/high", "EditMP", "both"): (1.0, 60.0, 0.0), ("rectangle/high", "KMP", "both"): (1.0, 61.0, 0.0)}
    records = _fake_records(spec, 50, rng)
    sets = summarise(records, ["paper", "via"])
    assert sets["avoid/high"]["EditMP"]["paper"] is sets["avoid/high"]["EditMP"]["via"]  # evaluated once
    assert sets["avoid/high"]["ProMP"]["paper"]["raw_success"] == 0.1
    assert sets["avoid/high"]["ProMP"]["via"]["raw_success"] == 0.8
    text = describe("avoid/high", sets["avoid/high"], ["paper", "via"], {"ProMP": 0.054, "EditMP": 0.974})
    assert "Raw success under the paper protocol: EditMP leads with 90.0 %" in text
    assert "Raw success under the via protocol: AdaptProMP leads with 100.0 %" in text
    assert "ProMP 80.0 % to 10.0 % raw (-70.0 points)" in text
    assert "EditMP and DMP take no via-points" in text
    assert "ProMP 5.4 % (here raw 10.0 % under paper, 80.0 % under via)" in text
    behind = text.split("Where EditMP does not lead: ")[1]
    assert "raw success: AdaptProMP (via) 100.0 %" in behind and "planning time: AdaptProMP (via)" in behind
    assert "ProMP (paper)" not in behind.split("planning time")[1].split(";")[0]  # slower than EditMP
    rect = describe("rectangle/high", sets["rectangle/high"], ["paper", "via"])
    assert "under both protocols" in rect and "Certified success is 100.0 % for every method" in rect
    res = {"command": "python benchmarks/tables.py", "wall_min": 1.0, "workers": 1, "n_demos": 8, "n_scenes": 50,
           "sets": sets, "fit_seconds": {"avoid/high:EditMP": 1.0, "avoid/high:GAMP@paper": 2.0,
                                         "avoid/high:GAMP@via": 3.0},
           "fit_errors": {"avoid/high:GAMP@paper": "RuntimeError: made up"}, "protocols": ["paper", "via"]}
    write_markdown(res, tmp_path / "t.md")
    md = (tmp_path / "t.md").read_text()
    for col in ("raw: paper protocol", "raw: via protocol", "certified: paper protocol", "certified: via protocol",
                "raw: both protocols", "the paper's", "nudge mm", "raw height_mm", "executed height_mm",
                "raw edge_mm", "executed orientation_deg", "duration s", "plan ms"):
        assert col in md, col
    assert "| EditMP * |" in md and "| ProMP | paper |" in md and "| ProMP | via |" in md
    assert "| GAMP | RuntimeError: made up" in md and "3.0 (via)" in md
    assert md.count("Where EditMP does not lead") + md.count("EditMP leads or ties") == 2  # a paragraph per set
    assert "Not in this table: RRTConnect" in md and "DMP (a point-to-point primitive" in md


def test_bad_protocol_is_an_argparse_error(capsys):
    from benchmarks.tables import main

    with pytest.raises(SystemExit) as e:
        main(["--protocol", "paper,via"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--protocol" in err and "invalid choice" in err
