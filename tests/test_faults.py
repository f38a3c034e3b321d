"""The fault table (wholearm faults): its rows are the runs' metrics."""

from __future__ import annotations

import json

from conftest import one_line_error

from wholearm.faults import FAULTS, markdown, run_faults, scenario
from wholearm.io import read_run


def test_the_nan_row_comes_from_its_two_runs(tmp_path):
    rows = run_faults(tmp_path, only=["nan-0.5s"], duration=2.5)
    assert [(r["fault"], r["estimation"]) for r in rows] == [("nan-0.5s", False),
                                                             ("nan-0.5s", True)]
    for r in rows:
        _, arrays, m = read_run(tmp_path / f"nan-0.5s-{'estimation' if r['estimation'] else 'raw'}")
        assert r["min_clearance_m"] == m["min_clearance_m"] and r["collided"] == m["collided"]
        assert r["fallbacks"] == m["fallbacks"] and m["completed"]
    raw, est = rows
    # the NaN burst is dropped like lost frames: without the estimate the last sane centre
    # is held, with it the estimate predicts on; neither falls back to the PID alone
    assert raw["fallbacks"] == 0 and raw["behaviour"] == "NaN dropped, held"
    assert est["fallbacks"] == 0 and "NaN dropped, estimate" in est["behaviour"]
    assert not est["collided"] and not raw["collided"]
    assert raw["min_clearance_m"] > 0.01 and est["min_clearance_m"] > 0.01
    table = (tmp_path / "faults.md").read_text()
    assert table == markdown(rows) and FAULTS["nan-0.5s"][0] in table
    assert json.loads((tmp_path / "faults.json").read_text()) == json.loads(
        json.dumps(rows))


def test_with_estimation_sets_the_documented_keys():
    sc = scenario("latency", True)
    assert sc["camera"] == {"latency_s": 0.2, "association": "gated"}
    assert sc["controller"]["estimation"] == "kalman"
    assert scenario("latency", False)["controller"] == {
        "avoidance": "gradient-flow", "gradient_flow": {"preset": "recommended"}}


def test_an_unknown_fault_is_refused_with_the_list(cli, tmp_path):
    r = cli("faults", "--out", tmp_path / "f", "--only", "earthquake")
    one_line_error(r, "--only", "earthquake", "lost-1s")
