"""Two runs of one suite side by side: the counted scenarios each one clears and the other
does not, and whether the difference is larger than chance.

A change to a method turns some scenarios into successes and others into failures. On the
suites of this project a change of a single option has turned up to six each way with the
count unchanged (docs/flow-design.md, section 10), so a count that moves by two or three
says little.
:func:`diff` pairs the two runs scenario by scenario and gives:

- each run's success rate over its counted scenarios with a 95 % Wilson score interval
  (Wilson, JASA 22, 1927: the binomial interval that keeps its coverage near 0 % and
  100 %);
- on the scenarios both count: the ones won (the second run clears them, the first does
  not) and lost, and the two-sided exact McNemar test of "neither run is better": under
  it a scenario that only one run clears is equally likely to be either run's, so the
  number won is binomial(won + lost, 1/2) (McNemar, "Note on the sampling error of the
  difference between correlated proportions or percentages", Psychometrika 12, 1947).

The statistics are scipy's (``scipy.stats.binomtest``; the ``stats`` extra).

    wholearm suite diff RUN_A RUN_B [--out FILE.md]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..exceptions import SuiteError
from .runner import DESCRIPTIVE
from .table import nan_equal, read_columns, read_csv

#: Columns a suite.csv must have for :func:`diff`.
NEEDED = ("scenario", "counted", "success")

#: Columns of suite.csv in which two runs of one suite agree, scenario by scenario: the
#: labels and the index's descriptive columns (the runner's), less those measured on a
#: simulated run, which another machine may give in other last digits.
SAME = ("feasible", "trivial", *(c for c in DESCRIPTIVE if not c.startswith(("nominal_",
                                                                              "oracle_"))))


def _scipy_stats():
    try:
        from scipy import stats
    except ImportError:
        raise SuiteError("wholearm suite diff needs scipy: pip install 'wholearm[stats]'") \
            from None
    return stats


def wilson(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate ``(low, high)``; (0, 1) for n = 0."""
    if n == 0:
        return 0.0, 1.0
    ci = _scipy_stats().binomtest(int(successes), int(n)).proportion_ci(
        confidence_level=level, method="wilson")
    return float(ci.low), float(ci.high)


def mcnemar_p(won: int, lost: int) -> float:
    """Two-sided exact McNemar p-value of ``won`` against ``lost`` discordant scenarios
    (1 when there are none)."""
    if won + lost == 0:
        return 1.0
    return float(_scipy_stats().binomtest(int(won), int(won + lost), 0.5).pvalue)


@dataclass(frozen=True)
class RunSummary:
    """One run: its label (method and overrides), successes over its counted scenarios and
    the rate's 95 % Wilson interval."""

    label: str
    successes: int
    counted: int
    low: float
    high: float

    @property
    def rate(self) -> float:
        """Successes over counted scenarios (NaN when none counts)."""
        return self.successes / self.counted if self.counted else float("nan")


@dataclass(frozen=True)
class SuiteDiff:
    """:func:`diff`'s result. ``won``: the common counted scenarios B clears and A does not
    (with A's failure); ``lost``: the other way (with B's failure)."""

    a: RunSummary
    b: RunSummary
    common: int
    a_common: int  # A's successes on the common scenarios
    b_common: int
    won: tuple[tuple[str, str], ...]
    lost: tuple[tuple[str, str], ...]
    only_a: int  # counted in A's table only
    only_b: int
    p_value: float

    def markdown(self) -> str:
        """The comparison as a short Markdown report."""
        def line(name: str, r: RunSummary) -> str:
            return (f"| {name} | {r.label} | {r.successes} of {r.counted} "
                    f"({100 * r.rate:.1f} %) | {100 * r.low:.1f}-{100 * r.high:.1f} % |")

        def names(pairs) -> str:
            return ", ".join(f"{s} ({why})" for s, why in pairs) if pairs else "none"

        out = ["# Two runs of one suite", "",
               "| run | method and overrides | success | 95 % interval (Wilson) |",
               "|---|---|---|---|", line("A", self.a), line("B", self.b), "",
               f"On the {self.common} scenarios both count: A {self.a_common}, "
               f"B {self.b_common}; B wins {len(self.won)} and loses {len(self.lost)}. "
               f"Exact McNemar test (two-sided) of no difference: p = {self.p_value:.3g}.",
               ""]
        if self.only_a or self.only_b:
            out += [f"Counted in one table only (left out of the pairing): A {self.only_a}, "
                    f"B {self.only_b}.", ""]
        out += [f"- won by B: {names(self.won)}", f"- lost by B: {names(self.lost)}", ""]
        return "\n".join(out)


def _table(path: str | Path) -> tuple[Path, list[dict]]:
    """The rows of one run's suite.csv, checked: the needed columns, one row per scenario,
    one method and overrides, and ``counted``/``success`` true or false."""
    p = Path(path)
    if p.is_dir():
        p = p / "suite.csv"
    columns = read_columns(p)
    missing = [c for c in NEEDED if c not in columns]
    if missing:
        raise SuiteError(f"{p} is not a suite.csv: no column {missing[0]!r}")
    rows = read_csv(p)
    seen: set[str] = set()
    for i, r in enumerate(rows, 1):
        name = r["scenario"]
        if name in seen:
            raise SuiteError(f"{p}: scenario {name!r} has more than one row: a suite.csv "
                             "holds one run of one method (a compare.csv holds several)")
        seen.add(name)
        for c in ("counted", "success"):
            if not (r[c] is None or isinstance(r[c], bool)):  # 1 == True: not a boolean
                raise SuiteError(f"{p}, row {i}: {c} must be true or false, got {r[c]!r}")
    methods = {(r.get("method"), r.get("overrides")) for r in rows}
    if len(methods) > 1:
        raise SuiteError(f"{p} holds runs of {len(methods)} methods or overrides: a "
                         "suite.csv holds one")
    return p, rows


def _summary(rows: list[dict]) -> tuple[str, dict[str, dict]]:
    counted = {r["scenario"]: r for r in rows if r.get("counted")}
    label = "?"
    if rows:
        label = str(rows[0].get("method") or "?")
        if rows[0].get("overrides"):
            label += f" ({rows[0]['overrides']})"
    return label, counted


def _same_scenarios(pa: Path, pb: Path, ca: dict[str, dict], cb: dict[str, dict],
                    common: list[str]) -> None:
    """Refuse two tables whose common scenarios differ in a descriptive column (the same
    names drawn by another suite: another --speed, --path-time or generator)."""
    for k in common:
        for c in SAME:
            if c in ca[k] and c in cb[k] and not nan_equal(ca[k][c], cb[k][c]):
                raise SuiteError(f"{pa} and {pb} are not runs of one suite: {k}'s {c} is "
                                 f"{ca[k][c]!r} in one and {cb[k][c]!r} in the other")


def diff(a: str | Path, b: str | Path) -> SuiteDiff:
    """Compare two runs of one suite (their folders or suite.csv files).

    Raises:
        RunFolderError: a table is missing or unreadable.
        SuiteError: a file is not a suite.csv (a needed column missing, a scenario in two
            rows, several methods, a ``counted`` or ``success`` neither true nor false),
            or the two runs count no scenario in common, or their common scenarios differ
            in a column that describes the scenario.
    """
    pa, rows_a = _table(a)
    pb, rows_b = _table(b)
    label_a, ca = _summary(rows_a)
    label_b, cb = _summary(rows_b)
    common = sorted(set(ca) & set(cb))
    if not common:
        raise SuiteError(f"{pa} and {pb} count no scenario in common: not runs of one suite")
    _same_scenarios(pa, pb, ca, cb, common)
    ok = {k: bool(r.get("success")) for k, r in ca.items()}
    okb = {k: bool(r.get("success")) for k, r in cb.items()}
    won = tuple((k, str(ca[k].get("failure") or "failed")) for k in common
                if okb[k] and not ok[k])
    lost = tuple((k, str(cb[k].get("failure") or "failed")) for k in common
                 if ok[k] and not okb[k])

    def summary(label: str, res: dict[str, bool]) -> RunSummary:
        s = sum(res.values())
        return RunSummary(label, s, len(res), *wilson(s, len(res)))

    return SuiteDiff(a=summary(label_a, ok), b=summary(label_b, okb), common=len(common),
                     a_common=sum(ok[k] for k in common), b_common=sum(okb[k] for k in common),
                     won=won, lost=lost, only_a=len(set(ca) - set(cb)),
                     only_b=len(set(cb) - set(ca)), p_value=mcnemar_p(len(won), len(lost)))
