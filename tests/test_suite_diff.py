"""`wholearm suite diff`: two runs of one suite paired scenario by scenario, the exact
McNemar test and the Wilson interval checked against their formulas."""

from __future__ import annotations

import math

import pytest
from conftest import one_line_error

from wholearm.exceptions import SuiteError
from wholearm.suite.diff import diff, mcnemar_p, wilson
from wholearm.suite.table import write_csv

COLUMNS = ("scenario", "method", "overrides", "counted", "success", "failure")


def _run(folder, successes: dict[str, bool | None], overrides: str = "") -> None:
    """A suite.csv in ``folder``: True/False a counted success/failure, None not counted."""
    folder.mkdir()
    rows = [{"scenario": k, "method": "gradient-flow", "overrides": overrides,
             "counted": ok is not None, "success": bool(ok),
             "failure": None if ok else "collision"} for k, ok in successes.items()]
    write_csv(folder / "suite.csv", rows, COLUMNS)


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def _two_sided(won: int, lost: int) -> float:
    n = won + lost
    tail = sum(math.comb(n, i) for i in range(min(won, lost) + 1)) / 2 ** n
    return min(1.0, 2 * tail)


@pytest.mark.parametrize("k,n", [(113, 135), (0, 12), (12, 12), (7, 10)])
def test_the_wilson_interval_is_the_formulas(k, n):
    np_lo, np_hi = wilson(k, n)
    lo, hi = _wilson(k, n)
    assert np_lo == pytest.approx(max(lo, 0.0), abs=1e-12)
    assert np_hi == pytest.approx(min(hi, 1.0), abs=1e-12)
    assert np_lo <= k / n <= np_hi


@pytest.mark.parametrize("won,lost", [(6, 6), (2, 4), (6, 0), (0, 9), (4, 1), (15, 5)])
def test_the_mcnemar_p_value_is_the_exact_binomial_tail(won, lost):
    assert mcnemar_p(won, lost) == pytest.approx(_two_sided(won, lost), rel=1e-12)


def test_two_runs_are_paired_on_the_scenarios_both_count(tmp_path):
    a = [False, False] + [True] * 8  # s0..s9, counted in both
    b = [True] * 6 + [False] * 4
    _run(tmp_path / "A", {**{f"s{i}": ok for i, ok in enumerate(a)}, "s10": True,
                          "s11": None})
    _run(tmp_path / "B", {**{f"s{i}": ok for i, ok in enumerate(b)}, "s11": True},
         overrides="controller.gradient_flow.scan_cap=0.2")
    d = diff(tmp_path / "A", tmp_path / "B" / "suite.csv")
    assert (d.a.successes, d.a.counted) == (9, 11)  # s10 counts for A's own rate
    assert (d.b.successes, d.b.counted) == (7, 11)  # s11 is counted in B's table
    assert (d.common, d.a_common, d.b_common) == (10, 8, 6)
    assert [s for s, _ in d.won] == ["s0", "s1"]
    assert [s for s, _ in d.lost] == ["s6", "s7", "s8", "s9"]
    assert d.won[0][1] == "collision"
    assert (d.only_a, d.only_b) == (1, 1)
    assert d.p_value == pytest.approx(44 / 64)  # 2 P(X <= 2), X ~ B(6, 1/2)
    assert (d.a.low, d.a.high) == pytest.approx(_wilson(9, 11))
    text = d.markdown()
    assert "9 of 11 (81.8 %)" in text and "B wins 2 and loses 4" in text
    assert "p = 0.688" in text and "scan_cap=0.2" in text


def test_a_clear_difference_is_significant_and_none_is_not(tmp_path):
    _run(tmp_path / "A", {f"s{i}": i >= 6 for i in range(20)})
    _run(tmp_path / "B", {f"s{i}": True for i in range(20)})
    d = diff(tmp_path / "A", tmp_path / "B")
    assert len(d.won) == 6 and not d.lost
    assert d.p_value == pytest.approx(2 / 64) and d.p_value < 0.05
    same = diff(tmp_path / "A", tmp_path / "A")
    assert not same.won and not same.lost and same.p_value == 1.0


def test_runs_of_different_suites_and_other_tables_are_refused(tmp_path, cli):
    _run(tmp_path / "A", {"s0": True, "s1": False})
    _run(tmp_path / "B", {"t0": True, "t1": False})
    with pytest.raises(SuiteError, match="no scenario in common"):
        diff(tmp_path / "A", tmp_path / "B")
    write_csv(tmp_path / "index.csv", [{"scenario": "s0", "counted": True}],
              ("scenario", "counted"))
    with pytest.raises(SuiteError, match="no column 'success'"):
        diff(tmp_path / "A", tmp_path / "index.csv")
    one_line_error(cli("suite", "diff", tmp_path / "A", tmp_path / "B"), "in common")
    one_line_error(cli("suite", "diff", tmp_path / "A", tmp_path / "missing"),
                   "cannot read")
    one_line_error(cli("suite", "diff", tmp_path / "A", tmp_path / "A", "--out",
                       tmp_path / "no" / "diff.md"), str(tmp_path / "no" / "diff.md"))
    out = tmp_path / "diff.md"
    r = cli("suite", "diff", tmp_path / "A", tmp_path / "A", "--out", out)
    assert r.returncode == 0, r.stderr
    assert out.read_text() == r.stdout and "B wins 0 and loses 0" in r.stdout


@pytest.mark.parametrize("n,least", [(6, 6), (9, 8), (12, 10), (16, 13)])
def test_the_wins_readme_says_a_change_needs(n, least):
    """README, "Comparing two runs": of n discordant scenarios a change must win ``least``
    for p < 0.05, and one fewer is not enough."""
    assert mcnemar_p(least, n - least) < 0.05
    assert mcnemar_p(least - 1, n - least + 1) >= 0.05


def test_tables_that_are_not_one_run_of_one_suite_are_refused(tmp_path, cli):
    """A compare.csv (several methods, a scenario in several rows), a success that is not
    true or false, an empty table, and the same names drawn by another suite."""
    _run(tmp_path / "A", {"s0": True, "s1": False})
    rows = [{"scenario": s, "method": m, "counted": True, "success": ok}
            for m, ok in (("gradient-flow", True), ("potential-field", False))
            for s in ("s0", "s1")]
    write_csv(tmp_path / "compare.csv", rows, ("scenario", "method", "counted", "success"))
    with pytest.raises(SuiteError, match="more than one row"):
        diff(tmp_path / "A", tmp_path / "compare.csv")
    write_csv(tmp_path / "two.csv", [{**rows[0]}, {**rows[3]}],
              ("scenario", "method", "counted", "success"))
    with pytest.raises(SuiteError, match="2 methods or overrides"):
        diff(tmp_path / "A", tmp_path / "two.csv")
    (tmp_path / "bad.csv").write_text("scenario,counted,success\ns0,true,no\n")
    with pytest.raises(SuiteError, match="row 1: success must be true or false, got 'no'"):
        diff(tmp_path / "A", tmp_path / "bad.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(SuiteError, match="not a suite.csv"):
        diff(tmp_path / "A", tmp_path / "empty.csv")
    cols = ("scenario", "counted", "success", "speed_factor")
    write_csv(tmp_path / "x1.csv", [{"scenario": "s0", "counted": True, "success": True,
                                     "speed_factor": 1.0}], cols)
    write_csv(tmp_path / "x2.csv", [{"scenario": "s0", "counted": True, "success": True,
                                     "speed_factor": 2.0}], cols)
    with pytest.raises(SuiteError, match="not runs of one suite: s0's speed_factor"):
        diff(tmp_path / "x1.csv", tmp_path / "x2.csv")
    one_line_error(cli("suite", "diff", tmp_path / "A", tmp_path / "compare.csv"),
                   "more than one row")
