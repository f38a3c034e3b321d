r"""Why the flow bursts, measured: the local growth rate of the sampled loop along a run.

Runs a scenario, keeps the loop's state every ``--every`` seconds, linearizes the loop's
one-period map there (:mod:`wholearm.stability`) and prints, per sample, the spectral
radius rho of dPhi (and log(rho) / T), which part of the loop carries the dominant mode,
and the same for the fastest-growing oscillatory mode, with the tracking error and the
clearance. The same recorded states can be evaluated under other designs (``--eval``): the
design's avoidance state is run forward along the recorded trajectory (see
:func:`wholearm.stability.replay`), and the loop with no avoidance is always evaluated
there too, as a floor.

    python benchmarks/loop_stability.py --scenario paper --set controller.gradient_flow.gamma=40
    python benchmarks/loop_stability.py --scenario paper-3x \
        --set controller.gradient_flow.gamma=25 \
        --eval "gamma 20" controller.gradient_flow.gamma=20 --fig out.png
    python benchmarks/loop_stability.py --report      # docs/stability.md, docs/img/stability_*.png

``--scenario`` is ``paper`` (the paper's run with the gradient flow), ``paper-3x`` (the same
text written in 20 s instead of 60 s, as in ``benchmarks/deviations.py``), ``stop``
(``tests/scenarios/stop.toml`` with the gradient flow) or a TOML path (taken as it is).
``--set key=value`` overrides a dotted key of the scenario (the value is read as TOML, or
as a string). The report takes about 3 minutes on one core.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wholearm import stability as st
from wholearm.metrics import clearances
from wholearm.paper import paper_scenario
from wholearm.scenario import build, resolve

ROOT = Path(__file__).resolve().parent.parent
STOP = ROOT / "tests" / "scenarios" / "stop.toml"


# -- scenarios and overrides ---------------------------------------------------------------
def base_scenario(name: str) -> dict:
    """The raw scenario for a --scenario value."""
    if name in ("paper", "paper-3x"):
        raw = paper_scenario()
        raw["controller"]["avoidance"] = "gradient-flow"
        if name == "paper-3x":
            raw["duration"] = 20.0  # the same text written 3x faster, the same obstacle
            raw["name"] = "paper-meca-3x"
        return raw
    if name == "stop":
        raw = tomllib.loads(STOP.read_text())
        raw["controller"]["avoidance"] = "gradient-flow"
        return raw
    path = Path(name)
    if not path.is_file():
        raise SystemExit(f"loop_stability: no scenario '{name}'; use paper, paper-3x, stop "
                         "or a TOML path")
    return tomllib.loads(path.read_text())


def _value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_sets(raw: dict, sets: list[str]) -> dict:
    """A copy of ``raw`` with ``key.sub=value`` overrides applied."""
    raw = copy.deepcopy(raw)
    for item in sets:
        key, sep, val = item.partition("=")
        if not sep:
            raise SystemExit(f"loop_stability: --set expects key=value, got '{item}'")
        *path, last = key.strip().split(".")
        d = raw
        for p in path:
            d = d.setdefault(p, {})
        d[last] = _value(val.strip())
    ctl = raw.get("controller", {})
    if ctl.get("avoidance", "none") != "gradient-flow":
        ctl.pop("gradient_flow", None)
    return raw


# -- one analysis --------------------------------------------------------------------------
@dataclass
class Case:
    """One recorded run and the local stability of designs at its states."""

    label: str
    raw: dict
    every: float
    metrics: dict = field(default_factory=dict)
    t: np.ndarray | None = None  # (N,) the run's instants
    err: np.ndarray | None = None  # (N,) [m] tracking error
    clear: np.ndarray | None = None  # (N,) [m] smallest clearance (NaN between samples)
    v_null: np.ndarray | None = None  # (N,) [rad/s] null-space joint velocity
    samples: np.ndarray | None = None  # (S,) sampled steps
    designs: dict[str, list[st.LocalStability]] = field(default_factory=dict)
    wall: dict[str, float] = field(default_factory=dict)


def null_velocity(sim, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Component of v along the task's null space at each step ``(N,)`` (n - m = 1)."""
    out = np.empty(len(q))
    for k in range(len(q)):
        J = sim.robot.kinematics(q[k], v[k]).J
        nb = np.linalg.svd(J)[2][-1]
        out[k] = abs(nb @ v[k])
    return out


def analyze(label: str, raw: dict, every: float, evals: list[tuple[str, list[str]]],
            start: float = 0.5, end: float | None = None, pid_floor: bool = True) -> Case:
    """Run ``raw``, keep its states, and evaluate it and each design of ``evals`` there."""
    case = Case(label, raw, every)
    sim = build(resolve(raw))
    steps = st.sample_steps(sim, every, start, end)
    w0 = time.perf_counter()
    res, snaps = st.record(sim, steps)
    case.wall["run"] = time.perf_counter() - w0
    a = res.arrays
    case.metrics = res.metrics
    case.t = a["t"]
    case.err = np.linalg.norm(a["x_master"] - a["x_slave"], axis=1)
    radii = a["obstacle_radius"]
    if len(radii):
        c = clearances(sim.robot, a["q"], a["obstacle_true"], radii, every=5)
        case.clear = np.nanmin(c, axis=(1, 2)) if c.size else None
    case.v_null = null_velocity(sim, a["q"], a["v"])
    case.samples = np.array([s.k for s in snaps])
    w0 = time.perf_counter()
    loop = st.LoopMap(sim)
    case.designs["run"] = st.along(loop, snaps)
    case.wall["linearize"] = time.perf_counter() - w0
    others = list(evals)
    if pid_floor:
        others.append(("no avoidance", ["controller.avoidance=none"]))
    for name, sets in others:
        w0 = time.perf_counter()
        sim_y = build(resolve(apply_sets(raw, sets)))
        snaps_y = st.replay(sim_y, a, case.samples)
        case.designs[name] = st.along(st.LoopMap(sim_y), snaps_y)
        case.wall[name] = time.perf_counter() - w0
    return case


# -- reading the results -------------------------------------------------------------------
def burst_time(case: Case, bound: float = 15e-3) -> float | None:
    """First instant after settling with a tracking error above ``bound`` [s]."""
    settle = case.metrics.get("settle_s", 2.0)
    idx = np.nonzero((case.t >= settle) & (case.err > bound))[0]
    return float(case.t[idx[0]]) if len(idx) else None


def crossings(ls: list[st.LocalStability], key=lambda x: x.rho, tol: float = 1e-4):
    """Intervals [t0, t1] of consecutive samples with key > 1 + tol."""
    out, cur = [], None
    for x in ls:
        if key(x) > 1 + tol:
            cur = [x.t, x.t] if cur is None else [cur[0], x.t]
        elif cur is not None:
            out.append(tuple(cur))
            cur = None
    if cur is not None:
        out.append(tuple(cur))
    return out


def _osc(x: st.LocalStability) -> float:
    return x.oscillatory.modulus if x.oscillatory else 0.0


def _part(md: st.Mode | None) -> str:
    if md is None:
        return "-"
    p = md.participation
    keys = [k for k in ("q", "v", "q_I", "tau_o", "S", "other") if k in p]
    return " ".join(f"{k} {100 * p[k]:.0f}" for k in keys)


def _fmt_mm(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{1000 * x:.1f}"


def row(case: Case, i: int) -> list[str]:
    """One table row for sample i."""
    x = case.designs["run"][i]
    k = case.samples[i]
    d, o = x.dominant, x.oscillatory
    clear = np.nanmin(case.clear[max(0, k - 5) : k + 6]) if case.clear is not None else None
    cells = [f"{x.t:.1f}", _fmt_mm(case.err[k]), _fmt_mm(clear), f"{case.v_null[k]:.2f}",
             f"{x.rho:.5f}", f"{x.growth_rate:+.2f}", f"{d.frequency_hz:.2f}",
             f"{d.carrier}", f"{o.modulus:.5f}" if o else "-",
             f"{o.frequency_hz:.2f}" if o else "-", _part(o),
             f"{o.null_share['q']:.2f}/{o.null_share['v']:.2f}" if o else "-"]
    for name in case.designs:
        if name != "run":
            cells.append(f"{case.designs[name][i].rho:.5f}")
    flags = []
    if x.held:
        flags.append("held " + ",".join(x.held))
    if x.kinked:
        flags.append(f"kinked {x.kinked}")
    if x.saturated:
        flags.append("sat " + ",".join(str(j + 1) for j in x.saturated))
    cells.append("; ".join(flags) or "-")
    return cells


def header(case: Case) -> list[str]:
    """Column names of :func:`row`."""
    cols = ["t [s]", "err [mm]", "clear [mm]", "|v_null| [rad/s]", "rho", "log(rho)/T [1/s]",
            "f [Hz]", "carrier", "osc abs(lambda)", "osc f [Hz]",
            "osc participation [%]", "osc null share q/v"]
    cols += [f"rho, {name}" for name in case.designs if name != "run"]
    cols.append("switches")
    return cols


def table(case: Case, rows: list[int] | None = None, md: bool = True) -> str:
    """The per-sample table (markdown or aligned text)."""
    idx = range(len(case.samples)) if rows is None else rows
    head = header(case)
    body = [row(case, i) for i in idx]
    if md:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in body]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[j]) for r in body)) if body else len(h)
              for j, h in enumerate(head)]
    fmt = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([fmt(head)] + [fmt(r) for r in body])


def summary(case: Case) -> dict:
    """Key numbers: crossings, burst, the mode at the first crossing, floors."""
    ls = case.designs["run"]
    tb = burst_time(case)
    settle = case.metrics.get("settle_s", 2.0)
    after = [x for x in ls if x.t >= settle]
    pre = [x for x in after if tb is None or x.t < tb]
    osc_cross = crossings(after, _osc)
    first = next((x for x in after if _osc(x) > 1 + 1e-4), None)
    out = {
        "label": case.label,
        "collided": case.metrics.get("collided"),
        "tracking_max_mm": 1000 * (case.metrics.get("tracking_max_m") or math.nan),
        "min_clearance_mm": 1000 * (case.metrics.get("min_clearance_m") or math.nan),
        "burst_s": tb,
        "rho_crossings": crossings(after),
        "osc_crossings": osc_cross,
        "first_osc_crossing": first,
        "max_osc_growth_pre": max((x.oscillatory.growth_rate for x in pre if x.oscillatory),
                                  default=math.nan),
        "max_rho_pre": max((x.rho for x in pre), default=math.nan),
        "share_pre_unstable": (np.mean([_osc(x) > 1 + 1e-4 for x in pre]) if pre else math.nan),
    }
    for name, ys in case.designs.items():
        if name == "run":
            continue
        ys_after = [y for y in ys if y.t >= settle]
        ys_pre = [y for y in ys_after if tb is None or y.t < tb]
        out[f"max_rho_pre[{name}]"] = max((y.rho for y in ys_pre), default=math.nan)
        out[f"max_osc_pre[{name}]"] = max((_osc(y) for y in ys_pre), default=math.nan)
        out[f"share_osc_unstable_pre[{name}]"] = (
            np.mean([_osc(y) > 1 + 1e-4 for y in ys_pre]) if ys_pre else math.nan)
    return out


# -- figure --------------------------------------------------------------------------------
def figure(case: Case, path: Path) -> Path:
    """Plot rho and the oscillatory mode against time, with the error, self-motion, clearance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = case.t[1] - case.t[0]
    ls = case.designs["run"]
    ts = np.array([x.t for x in ls])

    def rate(r):
        return np.log(np.maximum(np.asarray(r, float), 1e-12)) / T

    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True,
                           gridspec_kw={"height_ratios": [2.2, 1.2, 1]})
    a0 = ax[0]
    a0.plot(ts, rate([x.rho for x in ls]), "-", color="k", lw=1.1, label="rho(dPhi), this run")
    a0.plot(ts, rate([_osc(x) for x in ls]), ".", color="C3", ms=3.5,
            label="|lambda| of the leading oscillatory mode (> 0.2 Hz)")
    for j, name in enumerate(n for n in case.designs if n != "run"):
        a0.plot(ts, rate([y.rho for y in case.designs[name]]), "-", lw=0.9, color=f"C{j}",
                alpha=0.8, label=f"rho at the same states, {name}")
    a0.axhline(0.0, color="grey", lw=0.8, ls="--")
    a0.set_yscale("symlog", linthresh=1.0)
    a0.set_ylim(-5, 150)
    a0.set_ylabel("log(rho) / T [1/s]")
    sec = a0.secondary_yaxis("right", functions=(lambda g: np.exp(np.asarray(g) * T),
                                                 lambda r: rate(r)))
    sec.set_yticks([0.99, 0.998, 1.0, 1.002, 1.01, 1.05, 1.2])
    sec.set_yticklabels(["0.99", "0.998", "1", "1.002", "1.01", "1.05", "1.2"])
    sec.set_ylabel("rho = exp(T rate)")
    a0.legend(fontsize=7.5, loc="upper left")
    a0.set_title(case.label, fontsize=10)
    tb = burst_time(case)
    for a in ax:
        if tb is not None:
            a.axvline(tb, color="C3", lw=0.8, ls=":")
    a1 = ax[1]
    a1.semilogy(case.t, np.maximum(1000 * case.err, 1e-3), color="C0", lw=0.8)
    a1.set_ylabel("tracking error [mm]", color="C0")
    a1b = a1.twinx()
    a1b.semilogy(case.t, np.maximum(case.v_null, 1e-4), color="C1", lw=0.6, alpha=0.7)
    a1b.set_ylabel("|null-space v| [rad/s]", color="C1")
    a2 = ax[2]
    if case.clear is not None:
        ok = np.isfinite(case.clear)
        a2.plot(case.t[ok], 1000 * case.clear[ok], color="C2", lw=0.9)
        a2.axhline(0.0, color="C3", lw=0.8)
    a2.set_ylabel("min clearance [mm]")
    a2.set_xlabel("t [s]" + ("  (dotted: tracking error first above 15 mm)" if tb else ""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- the report ----------------------------------------------------------------------------
def report_cases() -> list[tuple[str, str, str, list[str], list[tuple[str, list[str]]]]]:
    """(file stem, label, scenario, sets, evals) of docs/stability.md."""
    g = "controller.gradient_flow.gamma"
    return [
        ("paper_g40", "paper scenario, gamma = 40 (bursts)", "paper", [f"{g}=40"],
         [("gamma 20", [f"{g}=20"]),
          ("gamma 40 + joint damping 0.3", ["controller.joint_damping=0.3"])]),
        ("paper_g20", "paper scenario, gamma = 20 (recommended, clears)", "paper", [], []),
        ("paper3x_g25", "paper task 3x faster, gamma = 25 (bursts)", "paper-3x", [f"{g}=25"],
         [("gamma 20", [f"{g}=20"])]),
        ("paper3x_g20", "paper task 3x faster, gamma = 20 (holds)", "paper-3x", [], []),
        ("stop_g20", "stops against the arm, gamma = 20 (recommended, clears)", "stop", [], []),
        ("stop_g40", "stops against the arm, gamma = 40 (bursts)", "stop", [f"{g}=40"],
         [("gamma 20", [f"{g}=20"])]),
    ]


def _intervals(iv) -> str:
    if not iv:
        return "never"
    parts = [f"{a:.1f}" if a == b else f"{a:.1f}-{b:.1f}" for a, b in iv[:6]]
    more = f" and {len(iv) - 6} more" if len(iv) > 6 else ""
    return ", ".join(parts) + more


def _near(case: Case, t0: float | None, before: int = 3, after: int = 6) -> list[int]:
    ts = np.array([x.t for x in case.designs["run"]])
    if t0 is None:
        return list(range(0, len(ts), max(1, len(ts) // 12)))
    i = int(np.argmin(np.abs(ts - t0)))
    return list(range(max(0, i - before), min(len(ts), i + after)))


def write_report(out: Path, every: float) -> None:
    """docs/stability.md and the figures."""
    img = out / "img"
    cases = []
    for stem, label, scen, sets, evals in report_cases():
        w0 = time.perf_counter()
        raw = apply_sets(base_scenario(scen), sets)
        case = analyze(label, raw, every, evals)
        figure(case, img / f"stability_{stem}.png")
        cases.append((stem, scen, sets, evals, case))
        print(f"{label}: {time.perf_counter() - w0:.0f} s", file=sys.stderr, flush=True)
    lines = [
        "# Why it bursts, measured: the loop's local growth rate along a run",
        "",
        "Output of `python benchmarks/loop_stability.py --report --every "
        f"{every:g}` (see `wholearm/stability.py`). For each run, the loop's one-period map "
        "Phi_k (plant by RK4 substeps, PID with integral, anti-windup and saturation, "
        "sensitivities (14), flow (10) with its leak, bound and anti-windup) is linearized "
        f"by central finite differences every {every:g} s, with the reference and the held "
        "obstacle measurement frozen at that instant. z = [q, v, q_I, tau_o, S] has 35 "
        "entries.",
        "",
        "How to read the tables:",
        "",
        "- **rho** is the spectral radius of dPhi_k, with the held states left out (a state "
        "that the map copies unchanged, such as q_I while a torque saturates or a component "
        "of tau_o frozen by the flow's anti-windup, is a pure integrator with an exact "
        "eigenvalue 1; such states are listed under *switches*). log(rho)/T is the equivalent "
        "continuous-time growth rate (T = 2 ms). Away from the burst rho sits just below 1: "
        "the slow modes of the PID's integral (about -0.01 to -0.05 1/s) and of the arm's "
        "self-motion, which has no stiffness of its own.",
        "- **osc** is the leading oscillatory mode (the largest |lambda| among modes faster "
        "than 0.2 Hz). Those slow real modes hide it from rho while it is stable.",
        "- **carrier** and **participation** say which part of the loop the mode lives in: "
        "participation factors |l_i r_i| (left and right eigenvectors) summed over each "
        "block, in percent; they do not depend on the units. The eigenvector shares (in "
        "`wholearm.stability.Mode.block_share`, scaled by 1 rad, 1 rad/s, 1 mm s, 1 N m) "
        "put most of the weight on S, whose entries simply move with the mode; the "
        "participation shows that S barely takes part in the oscillation.",
        "- **null share q/v**: the share of the mode's q and v parts in the task Jacobian's "
        "null space (one direction for the planar 3R arm); 1.00 is pure self-motion.",
        "- **rho, <design>**: the one-period map of another design evaluated at the same "
        "recorded states. That design's own state (tau_o and S) is obtained by running it "
        "along the recorded trajectory, fed the recorded q, v, q_I, reference and "
        "measurements (`wholearm.stability.replay`). That is sound for the question asked: "
        "the plant part of the state is the recorded one, and S forgets its past within "
        "1/forgetting = 0.5 s, so after a few seconds the replayed S is what that design "
        "would hold on this trajectory. Taking the state from that design's own run would "
        "compare different states. *no avoidance* is the PID loop alone at those states, "
        "the floor that no avoidance design can lower.",
        "- **switches**: saturated joints (sat), held states, and the number of "
        "finite-difference columns that straddle a switch (kinked). Saturation and the "
        "anti-windup switches make Phi piecewise smooth; the linearization is that of the "
        "switch pattern at the sample (steps 1e-6 of each block's scale), and a kinked "
        "column is an average of two one-sided slopes.",
        "- Eigenvalues of a frozen instant are an indicator for a moving trajectory, not a "
        "proof: they describe what a perturbation does while the state changes little "
        "compared with the mode's period.",
        "",
        "## Summary",
        "",
        "| run | collided | tracking max [mm] | burst (err > 15 mm) [s] | rho > 1 after 2 s "
        "[s] | oscillatory mode > 1 after 2 s [s] | share of samples before the burst with "
        "the oscillatory mode > 1 | fastest oscillatory growth before the burst [1/s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    sums = []
    for stem, scen, sets, evals, case in cases:
        s = summary(case)
        sums.append((stem, scen, sets, evals, case, s))
        tb = "-" if s["burst_s"] is None else f"{s['burst_s']:.1f}"
        lines.append(
            f"| {case.label} | {'yes' if s['collided'] else 'no'} | "
            f"{s['tracking_max_mm']:.1f} | {tb} | {_intervals(s['rho_crossings'])} | "
            f"{_intervals(s['osc_crossings'])} | {100 * s['share_pre_unstable']:.0f} % | "
            f"{s['max_osc_growth_pre']:+.2f} |")
    lines += ["", "The same states under other designs (before the burst; after 2 s):", "",
              "| run | design evaluated at the run's states | max rho | max oscillatory "
              "abs(lambda) | share of samples with the oscillatory mode > 1 |",
              "|---|---|---|---|---|"]
    for _stem, _scen, _sets, _evals, case, s in sums:
        pre = [x for x in case.designs["run"]
               if x.t >= 2.0 and (s["burst_s"] is None or x.t < s["burst_s"])]
        lines.append(f"| {case.label} | the run's own | {s['max_rho_pre']:.5f} | "
                     f"{max((_osc(x) for x in pre), default=math.nan):.5f} | "
                     f"{100 * s['share_pre_unstable']:.0f} % |")
        for name in case.designs:
            if name == "run":
                continue
            lines.append(f"| {case.label} | {name} | {s[f'max_rho_pre[{name}]']:.5f} | "
                         f"{s[f'max_osc_pre[{name}]']:.5f} | "
                         f"{100 * s[f'share_osc_unstable_pre[{name}]']:.0f} % |")
    lines.append("")
    for stem, scen, sets, evals, case, s in sums:
        cmd = f"python benchmarks/loop_stability.py --scenario {scen} --every {every:g}"
        cmd += "".join(f" --set {x}" for x in sets)
        cmd += "".join(f" --eval \"{n}\" {' '.join(v)}" for n, v in evals)
        first = s["first_osc_crossing"]
        lines += [f"## {case.label}", "", f"`{cmd}`", "",
                  f"![{case.label}](img/stability_{stem}.png)", ""]
        if first is not None:
            o = first.oscillatory
            lines += [
                f"The oscillatory mode first crosses one at t = {first.t:.1f} s: "
                f"|lambda| = {o.modulus:.5f} ({o.growth_rate:+.2f} 1/s), "
                f"{o.frequency_hz:.2f} Hz, participation {_part(o)} %, null share of q/v "
                f"{o.null_share['q']:.2f}/{o.null_share['v']:.2f}.", ""]
        else:
            lines += ["The oscillatory mode stays below one after 2 s.", ""]
        t0 = first.t if first is not None else None
        lines += ["Samples around the first crossing:" if t0 is not None
                  else "Samples along the run:", "", table(case, _near(case, t0)), ""]
        tb = s["burst_s"]
        if tb is not None:
            lines += ["Samples around the burst:", "", table(case, _near(case, tb, 5, 4)), ""]
        run_wall = case.wall.get("run", 0.0)
        lin_wall = case.wall.get("linearize", 0.0)
        lines += [f"Wall time: run {run_wall:.0f} s, linearization at "
                  f"{len(case.samples)} states {lin_wall:.0f} s.", ""]
    (out / "stability.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(out / "stability.md")


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper", help="paper, paper-3x, stop or a TOML path")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a dotted scenario key (repeatable)")
    ap.add_argument("--every", type=float, default=0.2, help="sampling period [s] (0.2)")
    ap.add_argument("--start", type=float, default=0.5, help="first sample [s]")
    ap.add_argument("--end", type=float, default=None, help="last sample [s]")
    ap.add_argument("--eval", nargs="+", action="append", default=[],
                    metavar=("NAME", "KEY=VALUE"),
                    help="evaluate another design at the run's states: a name, then its "
                    "overrides on top of the run's scenario (repeatable)")
    ap.add_argument("--no-floor", action="store_true",
                    help="skip the PID-only evaluation at the same states")
    ap.add_argument("--fig", type=Path, help="write the figure here (needs matplotlib)")
    ap.add_argument("--report", action="store_true",
                    help="write docs/stability.md and docs/img/stability_*.png")
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="report folder (docs)")
    args = ap.parse_args(argv)
    if args.report:
        write_report(args.out, args.every)
        return 0
    raw = apply_sets(base_scenario(args.scenario), args.set)
    evals = [(e[0], e[1:]) for e in args.eval]
    label = f"{args.scenario} " + " ".join(args.set)
    case = analyze(label.strip(), raw, args.every, evals, args.start, args.end,
                   pid_floor=not args.no_floor)
    print(table(case, md=False))
    s = summary(case)
    print(f"\ncollided {s['collided']}, tracking max {s['tracking_max_mm']:.1f} mm, "
          f"burst {s['burst_s']}, rho > 1 after 2 s at {_intervals(s['rho_crossings'])}, "
          f"oscillatory mode > 1 at {_intervals(s['osc_crossings'])}")
    if args.fig:
        print(figure(case, args.fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
