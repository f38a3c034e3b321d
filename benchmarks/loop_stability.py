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
#: rho above 1 + TOL counts as growing: 0.1 1/s at T = 2 ms, a 10 s time constant. The PID
#: loop's own self-motion mode sits within about 3e-4 of 1 (the null space has no stiffness
#: of its own; the task force gives it a small one of either sign).
TOL = 2e-4
#: [s] the master starts writing (hold_start); before, the start-up transient.
WRITING = 3.0


@dataclass
class Case:
    """One recorded run and the local stability of designs at its states."""

    label: str
    raw: dict
    every: float
    sim: object = None
    arrays: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    t: np.ndarray | None = None  # (N,) the run's instants
    err: np.ndarray | None = None  # (N,) [m] tracking error
    clear: np.ndarray | None = None  # (N,) [m] smallest clearance (NaN between samples)
    v_null: np.ndarray | None = None  # (N,) [rad/s] null-space joint velocity
    samples: np.ndarray | None = None  # (S,) sampled steps
    designs: dict[str, list[st.LocalStability]] = field(default_factory=dict)
    zoom: list[st.LocalStability] = field(default_factory=list)
    zoom_samples: np.ndarray | None = None
    wall: dict[str, float] = field(default_factory=dict)


def null_velocity(sim, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """|Component of v along the task's null space| at each step ``(N,)`` (n - m = 1)."""
    out = np.empty(len(q))
    for k in range(len(q)):
        J = sim.robot.kinematics(q[k], v[k]).J
        out[k] = abs(np.linalg.svd(J)[2][-1] @ v[k])
    return out


def analyze(label: str, raw: dict, every: float, evals: list[tuple[str, list[str]]],
            start: float = 0.5, end: float | None = None, pid_floor: bool = True) -> Case:
    """Run ``raw``, keep its states, and evaluate it and each design of ``evals`` there."""
    case = Case(label, raw, every)
    sim = build(resolve(raw))
    case.sim = sim
    steps = st.sample_steps(sim, every, start, end)
    w0 = time.perf_counter()
    res, snaps = st.record(sim, steps)
    case.wall["run"] = time.perf_counter() - w0
    a = res.arrays
    case.arrays, case.metrics, case.t = a, res.metrics, a["t"]
    case.err = np.linalg.norm(a["x_master"] - a["x_slave"], axis=1)
    radii = a["obstacle_radius"]
    if len(radii):
        c = clearances(sim.robot, a["q"], a["obstacle_true"], radii, every=5)
        case.clear = np.full(len(c), np.nan)
        case.clear[::5] = c[::5].min(axis=(1, 2))
    case.v_null = null_velocity(sim, a["q"], a["v"])
    case.samples = np.array([s.k for s in snaps])
    w0 = time.perf_counter()
    case.designs["run"] = st.along(st.LoopMap(sim), snaps)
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


def zoom(case: Case, t0: float, t1: float, every: float = 0.02) -> None:
    """Linearize the run's own loop every ``every`` s on [t0, t1] (states replayed)."""
    sim = case.sim
    steps = st.sample_steps(sim, every, max(t0, 0.0), t1)
    snaps = st.replay(sim, case.arrays, steps)
    case.zoom = st.along(st.LoopMap(sim), snaps)
    case.zoom_samples = steps


# -- reading the results -------------------------------------------------------------------
def burst_time(case: Case, bound: float = 15e-3) -> float | None:
    """First instant after settling with a tracking error above ``bound`` [s]."""
    settle = case.metrics.get("settle_s", 2.0)
    idx = np.nonzero((case.t >= settle) & (case.err > bound))[0]
    return float(case.t[idx[0]]) if len(idx) else None


def _osc(x: st.LocalStability) -> float:
    return x.oscillatory.modulus if x.oscillatory else 0.0


def crossings(ls: list[st.LocalStability], key=lambda x: x.rho, tol: float = TOL):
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


def _part(md: st.Mode | None) -> str:
    if md is None:
        return "-"
    p = md.participation
    return " ".join(f"{k} {100 * p[k]:.0f}" for k in ("q", "v", "q_I", "tau_o", "S", "other")
                    if k in p)


def _fmt_mm(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{1000 * x:.1f}"


def _coupled(x: st.LocalStability) -> bool:
    """Growing while every diagonal block alone is not: made by the couplings."""
    return x.rho > 1 + TOL and max(x.block_rho.values()) <= 1 + TOL


def row(case: Case, i: int, ls: list[st.LocalStability] | None = None,
        steps: np.ndarray | None = None, others: bool = True) -> list[str]:
    """One table row for sample i."""
    ls = case.designs["run"] if ls is None else ls
    steps = case.samples if steps is None else steps
    x, k = ls[i], steps[i]
    d, o = x.dominant, x.oscillatory
    clear = np.nanmin(case.clear[max(0, k - 5) : k + 6]) if case.clear is not None else None
    b = x.block_rho
    cells = [f"{x.t:.2f}", _fmt_mm(case.err[k]), _fmt_mm(clear), f"{case.v_null[k]:.2f}",
             f"{x.rho:.5f}", f"{x.growth_rate:+.2f}", f"{d.frequency_hz:.2f}", _part(d),
             f"{d.null_share['q']:.2f}/{d.null_share['v']:.2f}",
             "/".join(f"{b[g]:.4f}" for g in ("plant", "tau_o", "S") if g in b),
             f"{o.modulus:.5f} at {o.frequency_hz:.2f} Hz" if o else "-"]
    if others:
        cells += [f"{case.designs[n][i].rho:.5f}" for n in case.designs if n != "run"]
    flags = []
    if x.held:
        flags.append("held " + ",".join(x.held))
    if x.kinked:
        flags.append(f"kinked {x.kinked}")
    if x.saturated:
        flags.append("sat " + ",".join(str(j + 1) for j in x.saturated))
    cells.append("; ".join(flags) or "-")
    return cells


def header(case: Case, others: bool = True) -> list[str]:
    """Column names of :func:`row`."""
    cols = ["t [s]", "err [mm]", "clear [mm]", "abs(v_null) [rad/s]", "rho",
            "log(rho)/T [1/s]", "f [Hz]", "participation [%]", "null share q/v",
            "block rho plant/tau_o/S", "osc mode abs(lambda)"]
    if others:
        cols += [f"rho, {name}" for name in case.designs if name != "run"]
    cols.append("switches")
    return cols


def table(case: Case, rows, md: bool = True, zoomed: bool = False) -> str:
    """The per-sample table (markdown or aligned text)."""
    ls = case.zoom if zoomed else None
    steps = case.zoom_samples if zoomed else None
    head = header(case, not zoomed)
    body = [row(case, i, ls, steps, not zoomed) for i in rows]
    if md:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])
    widths = [max([len(h)] + [len(r[j]) for r in body]) for j, h in enumerate(head)]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True))
                     for r in [head] + body)


def _window(case: Case, ls: list[st.LocalStability], tb: float | None):
    return [x for x in ls if x.t >= WRITING and (tb is None or x.t < tb)]


def onset(ls: list[st.LocalStability], share: float = 0.8) -> int:
    """Index of the earliest sample from which ``share`` of the remaining ones grow."""
    up = np.array([x.rho > 1 + TOL for x in ls], float)
    tail = np.cumsum(up[::-1])[::-1] / np.arange(len(up), 0, -1)
    ok = np.nonzero(tail >= share)[0]
    return int(ok[0]) if len(ok) else len(ls) - 1


def summary(case: Case) -> dict:
    """Key numbers of a case: growing samples, their mode, the other designs, the zoom."""
    ls = case.designs["run"]
    tb = burst_time(case)
    win = _window(case, ls, tb)
    up = [x for x in win if x.rho > 1 + TOL]
    first = next((x for x in win if _osc(x) > 1 + TOL), None)
    first_k = int(case.samples[ls.index(first)]) if first is not None else 0
    part = {k: float(np.mean([x.dominant.participation[k] for x in up])) for k in
            (up[0].dominant.participation if up else {})}
    osc_up = [x.dominant for x in up if x.dominant.frequency_hz > 0.2]
    out = {
        "collided": case.metrics.get("collided"),
        "tracking_max_mm": 1000 * (case.metrics.get("tracking_max_m") or math.nan),
        "burst_s": tb,
        "n_window": len(win),
        "share_up": len(up) / len(win) if win else math.nan,
        "intervals": crossings(win),
        "first_osc": first,
        "coupled": float(np.mean([_coupled(x) for x in up])) if up else math.nan,
        "participation_up": part,
        "f_up": float(np.median([m.frequency_hz for m in osc_up])) if osc_up else math.nan,
        "share_osc_up": len(osc_up) / len(up) if up else math.nan,
        "null_up": float(np.median([x.dominant.null_share["q"] for x in up])) if up
        else math.nan,
        "max_rate": max((x.growth_rate for x in win), default=math.nan),
        "startup_max_rho": max((x.rho for x in ls if 1.0 <= x.t < WRITING), default=math.nan),
        "startup_part": max((x for x in ls if 1.0 <= x.t < WRITING),
                            key=lambda x: x.rho).dominant.participation,
        "kinked": float(np.mean([x.kinked > 0 for x in ls])),
        "osc_rate_median": float(np.median([x.oscillatory.growth_rate for x in win
                                            if x.oscillatory])) if win else math.nan,
        "startup_err_max_mm": 1000 * float(np.max(case.err[(case.t >= 1.0)
                                                           & (case.t < WRITING)])),
        "v_null_max": float(np.max(case.v_null[case.t >= WRITING])),
        "held": float(np.mean([bool(x.held) for x in ls if x.t >= WRITING])),
        "kinked_unsaturated": int(sum(x.kinked > 0 and not x.saturated for x in ls)),
        "kinked_blocks": sorted({n.split("[")[0] for x in ls for n in x.kinked_states}),
        "first_osc_clear_mm": (1000 * float(np.nanmin(case.clear[
            max(0, first_k - 5) : first_k + 6])) if first is not None and case.clear is not None
            else math.nan),
        "designs": {},
    }
    for name, ys in case.designs.items():
        yw = _window(case, ys, tb)
        out["designs"][name] = {
            "max_rho": max((y.rho for y in yw), default=math.nan),
            "share_up": float(np.mean([y.rho > 1 + TOL for y in yw])) if yw else math.nan,
            "share_osc_up": float(np.mean([_osc(y) > 1 + TOL for y in yw])) if yw else math.nan,
        }
    if case.zoom:
        z = case.zoom
        zup = [x for x in z if x.rho > 1 + TOL]
        out["zoom"] = {
            "t0": z[0].t, "t1": z[-1].t, "share_up": len(zup) / len(z),
            "max_rho": max(x.rho for x in z),
            "max_plant": max(x.block_rho["plant"] for x in z),
            "max_S": max(x.block_rho.get("S", 0.0) for x in z),
            "saturated": float(np.mean([bool(x.saturated) for x in z])),
            "coupled": float(np.mean([_coupled(x) for x in zup])) if zup else math.nan,
            "first_plant_up": next((x.t for x in z if x.block_rho["plant"] > 1 + TOL), None),
            "onset": onset(z),
            "first_sat": next((x.t for x in z if x.saturated), None),
        }
    return out


# -- figure --------------------------------------------------------------------------------
def figure(case: Case, path: Path) -> Path:
    """Plot rho and the oscillatory mode against time, with error, self-motion, clearance."""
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
    a0.plot(ts, rate([x.rho for x in ls]), "-", color="k", lw=1.1,
            label="rho(dPhi) of this run's loop")
    a0.plot(ts, rate([_osc(x) for x in ls]), ".", color="C3", ms=3.5,
            label="abs(lambda) of its leading oscillatory mode (> 0.2 Hz)")
    for j, name in enumerate(n for n in case.designs if n != "run"):
        a0.plot(ts, rate([y.rho for y in case.designs[name]]), "-", lw=0.9, color=f"C{j}",
                alpha=0.75, label=f"rho at the same states: {name}")
    a0.axhline(0.0, color="grey", lw=0.8, ls="--")
    a0.set_yscale("symlog", linthresh=1.0)
    a0.set_ylim(-4, 150)
    a0.set_ylabel("log(rho) / T [1/s]\n(rho = exp(0.002 s x rate))")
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
    a1b.set_ylabel("abs(null-space v) [rad/s]", color="C1")
    a2 = ax[2]
    if case.clear is not None:
        ok = np.isfinite(case.clear)
        a2.plot(case.t[ok], 1000 * case.clear[ok], color="C2", lw=0.9)
        a2.axhline(0.0, color="C3", lw=0.8)
    a2.set_ylabel("min clearance [mm]")
    a2.set_xlabel("t [s]" + ("   (dotted: tracking error first above 15 mm)" if tb else ""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# -- the report ----------------------------------------------------------------------------
def report_cases() -> list[tuple[str, str, str, list[str], list[tuple[str, list[str]]]]]:
    """(file stem, label, scenario, sets, evals) of docs/stability.md.

    The runs are the first release's first-order flow (preset "gradient"); at their states
    the recommended flow (the LM step with null-space damping, docs/flow-design.md) is
    evaluated at its own gamma and at 4 times it.
    """
    g = "controller.gradient_flow.gamma"
    old = 'controller.gradient_flow.preset="gradient"'
    lm = [("recommended", ['controller.gradient_flow.preset="recommended"', f"{g}=40"]),
          ("recommended, gamma x4",
           ['controller.gradient_flow.preset="recommended"', f"{g}=160"])]
    damped = ("gamma 40 + joint damping 0.3", ["controller.joint_damping=0.3"])
    return [
        ("paper_g40", "paper scenario, first-order flow, gamma = 40 (bursts)", "paper",
         [old, f"{g}=40"], [("gamma 20", [f"{g}=20"]), damped, *lm]),
        ("paper_g20", "paper scenario, first-order flow, gamma = 20 (clears)", "paper",
         [old], lm),
        ("paper3x_g25", "paper task 3x faster, first-order flow, gamma = 25 (bursts)",
         "paper-3x", [old, f"{g}=25"], [("gamma 20", [f"{g}=20"]), *lm]),
        ("paper3x_g20", "paper task 3x faster, first-order flow, gamma = 20 (holds)",
         "paper-3x", [old], []),
        ("stop_g40", "stops against the arm, first-order flow, gamma = 40 (bursts)", "stop",
         [old, f"{g}=40"], [("gamma 20", [f"{g}=20"]), *lm]),
        ("stop_g20", "stops against the arm, first-order flow, gamma = 20 (clears)", "stop",
         [old], []),
    ]


def _intervals(iv, limit: int = 5) -> str:
    if not iv:
        return "never"
    parts = [f"{a:.1f}" if a == b else f"{a:.1f}-{b:.1f}" for a, b in iv[:limit]]
    return ", ".join(parts) + (f" and {len(iv) - limit} more" if len(iv) > limit else "")


def _rows_near(ls: list[st.LocalStability], t0: float, before: int, after: int) -> list[int]:
    ts = np.array([x.t for x in ls])
    i = int(np.argmin(np.abs(ts - t0)))
    return list(range(max(0, i - before), min(len(ts), i + after)))


def _pct(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.0f} %"


INTRO = """\
# Why it bursts, measured: the loop's local growth rate along a run

Output of `{cmd}` (code: `wholearm/stability.py`, `benchmarks/loop_stability.py`). For each
run, the loop's one-period map Phi_k, z_k -> z_(k+1), is built as the loop runs: the plant by
RK4 substeps, the PID with its integral, anti-windup and saturation, the sensitivities (14)
and the flow (10) with its leak, bound and anti-windup. The reference, its difference and the
held obstacle measurement are frozen at the instant. Phi_k is linearized by central finite
differences every {every:g} s. The state z = [q, v, q_I, tau_o, S] has 3 + 3 + 2 + 3 + 24 = 35
entries. The steps are 1e-6 of each block's scale: 1 rad, 1 rad/s, 1 mm s, 1 N m, and their
ratios for S. The map reproduces the recorded next state to round-off
(`tests/test_stability.py`).

How to read it:

- **rho** is the spectral radius of dPhi_k, and log(rho)/T the continuous-time growth rate
  (T = 2 ms). A sample counts as *growing* when rho > 1 + {tol:g} (0.1 1/s). Away from
  trouble rho sits just below 1. That is the slow mode of the PID integral (about -0.01 to
  -0.05 1/s), and of the self-motion, which has no stiffness of its own. The **osc mode** is
  the leading mode faster than 0.2 Hz. Those slow real modes hide it from rho while it is
  stable.
- **Held states.** A state that the map copies unchanged has a unit row in dPhi: an exact
  eigenvalue 1, with no feedback. This is q_I while a torque saturates (anti-windup), or a
  component of tau_o that the flow's anti-windup freezes, or tau_o before the flow starts at
  1 s. Such states are named under *switches* and left out of rho.
- **participation** says which part of the loop a mode lives in. It is the participation
  factor abs(l_i r_i) (left and right eigenvectors) summed over each block, in percent, and
  it does not depend on units. The eigenvector's own shares (`Mode.block_share`, in the
  scaled units above) put most of the weight on S, whose 24 entries all move with the mode.
  The participation shows that the oscillation lives in q, v and tau_o, and that S takes a
  smaller part.
- **null share q/v** is the share of the mode's q and v parts that lies in the task
  Jacobian's null space. That space is one direction for the planar 3R arm, and 1.00 is pure
  self-motion.
- **block rho plant/tau_o/S** is the spectral radius of each diagonal block alone. *plant* is
  the sampled PID loop with tau_o and S held. *tau_o* is the flow's leak, or 0 where the
  bound clips tau_o. *S* is the update of (14) alone: implicit Euler of A - forgetting, so it
  exceeds one only where the PID loop itself is locally unstable (A has an eigenvalue beyond
  2 1/s). A growing sample whose blocks are all below one is made by the **couplings**: the
  flow's feedback through the arm.
- **rho, <design>** is the one-period map of another design, evaluated at the same recorded
  states. That design's own state (tau_o and S) comes from running it along the recorded
  trajectory, fed the recorded q, v, q_I, reference and measurements
  (`wholearm.stability.replay`). This answers the question asked, because the plant part of
  the state is the recorded one. S forgets its past within 1/forgetting = 0.5 s, so after a
  few seconds the replayed S is what that design would hold on this trajectory. Taking the
  state from that design's own run would compare different states. *no avoidance* is the
  PID loop alone at those states. Its self-motion mode sits within about 3e-4 of one, on
  either side: no design can be asked to go below that floor without giving the self-motion
  a stiffness of its own.
- **switches**: saturated joints (sat), held states, and kinked columns. Saturation, the
  anti-windup switches, the bound on tau_o and the barrier's clip make Phi piecewise smooth,
  so the linearization is that of the switch pattern at the sample. A *kinked* column (its
  forward and backward differences disagree) straddles a switch and averages two slopes.
- The eigenvalues of a frozen instant are an indicator for a moving trajectory, not a
  proof: they describe what a perturbation does while the state changes little over the
  mode's period. The figures show the measured self-motion velocity beside them.
"""


def findings(by: dict[str, tuple[Case, dict]]) -> list[str]:
    """The findings paragraph, with the numbers of this report."""
    def g(stem):
        return by[stem][1]

    def cl(stem):
        return by[stem][0]

    p40, p20, f25, f20, s40, s20 = (g(k) for k in ("paper_g40", "paper_g20", "paper3x_g25",
                                                   "paper3x_g20", "stop_g40", "stop_g20"))
    pp = p40["participation_up"]
    z40, z25 = p40["zoom"], f25["zoom"]
    floor = [g(k)["designs"]["no avoidance"] for k in ("paper_g40", "paper3x_g25", "stop_g40")]
    d40 = p40["designs"]
    damped = d40.get("gamma 40 + joint damping 0.3", {})
    on25 = cl("paper3x_g25").zoom[z25["onset"]].t
    c40 = cl("stop_g40")
    lc0, lc1 = s40["first_osc"].t + 8.0, s40["burst_s"] - 1.0
    lcw = (c40.t >= lc0) & (c40.t < lc1)
    lc_v = float(np.percentile(np.abs(c40.arrays["v"][lcw]).max(axis=1), 99))
    ratio = np.abs(c40.arrays["tau_o"][lcw]) / c40.sim.avoidance.tau_max
    lc_tau = float(np.percentile(ratio.max(axis=1), 99))
    lc_bound = float((ratio >= 0.999).any(axis=1).mean())
    lc_sat = float(c40.arrays["saturated"][lcw].any(axis=1).mean())
    return [
        "", "## Findings (today's flow)", "",
        f"- **The mode that bursts is the flow's self-motion oscillation.** When the bursting "
        f"runs grow, the dominant mode lies in the task's null space (median null share "
        f"{p40['null_up']:.2f}, {s40['null_up']:.2f} and {f25['null_up']:.2f}) at a median "
        f"{p40['f_up']:.1f} Hz (paper, gamma 40), {s40['f_up']:.1f} Hz (stops against the arm, "
        f"gamma 40) and {f25['f_up']:.1f} Hz (3x task, gamma 25). On the paper run its "
        f"participation is q {100 * pp['q']:.0f} %, v {100 * pp['v']:.0f} %, tau_o "
        f"{100 * pp['tau_o']:.0f} %, S {100 * pp['S']:.0f} % and q_I {100 * pp['q_I']:.0f} %. "
        "This is the loop that the README names: tau_o integrates the gradient, and the "
        "self-motion integrates tau_o. "
        f"In {_pct(p40['coupled'])} of those growing samples (paper, gamma 40; "
        f"{_pct(s40['coupled'])} and {_pct(f25['coupled'])} in the other two) every diagonal "
        "block is stable on its own: the plant with the PID, the leak of tau_o and (14). So the "
        "mode is made by the coupling, the flow's feedback through the arm's undamped "
        "self-motion.",
        f"- **Paper scenario, gamma 40.** The oscillatory mode first grows at "
        f"{p40['first_osc'].t:.1f} s, as the obstacle approaches the arm (smallest clearance "
        f"{p40['first_osc_clear_mm']:.0f} mm), at {p40['first_osc'].oscillatory.growth_rate:+.2f}"
        f" 1/s. It then grows in {_pct(p40['share_up'])} of the samples up to the burst at "
        f"{p40['burst_s']:.1f} s, and in {_pct(z40['share_up'])} of those in the last 1.5 s "
        f"(up to {max(x.growth_rate for x in cl('paper_g40').zoom):+.0f} 1/s). The self-motion "
        "velocity grows with it (figure). With gamma 20 on the same scenario, "
        f"{_pct(p20['share_up'])} of the samples grow (isolated blips). The oscillatory "
        f"mode's median rate is {p20['osc_rate_median']:+.2f} 1/s there, against "
        f"{p40['osc_rate_median']:+.2f} 1/s at gamma 40.",
        f"- **Stops against the arm, gamma 40.** The mode grows from {s40['first_osc'].t:.1f} s "
        f"on, over {_intervals(s40['intervals'], 3)} s. From {lc0:.0f} s to {lc1:.0f} s the "
        "self-motion oscillates with a roughly steady amplitude (figure). Over that span the "
        f"largest joint speed is {lc_v:.0f} rad/s and abs(tau_o) is "
        f"{100 * lc_tau:.0f} % of its bound (99th percentiles). tau_o sits at its bound in "
        f"{_pct(lc_bound)} of the steps, and a torque saturates in {_pct(lc_sat)}. This is a "
        "limit cycle"
        + (", whose size is set by the loop's nonlinearity, not by the bound."
           if lc_bound < 0.05 else ".")
        + " The frozen-time rho stays above one "
        "along it: that describes the local stretching along a finite oscillation, not a "
        f"growth of its amplitude. The burst comes at {s40['burst_s']:.1f} s.",
        f"- **Stops against the arm, gamma 20, the recommended preset, clears.** Its loop also "
        f"grows, over {_intervals(s20['intervals'], 3)} s, at up to {s20['max_rate']:+.1f} 1/s, "
        f"and the self-motion reaches {s20['v_null_max']:.0f} rad/s. This is the flow swinging "
        "the arm over to its mirrored posture, which is how this scenario is cleared. The "
        "growth stops once the arm has swung over and the clearance has grown (figure). The "
        "scenario is cleared through a short instability, not by a stable loop.",
        f"- **3x task, gamma 25.** Before {on25:.2f} s the loop grows only in short blips "
        f"({_intervals([iv for iv in f25['intervals'] if iv[1] < on25], 4)} s); from then "
        f"on it grows almost all the time. At {z25['first_sat']:.2f} s, where the reference "
        f"turns sharply, a torque saturates ({_pct(z25['saturated'])} of the samples of the last "
        f"1.5 s). The plant block alone then exceeds one (up to {z25['max_plant']:.4f}): a "
        "saturated joint "
        "passes no PID feedback. S of (14) copies that instability (S block up to "
        f"{z25['max_S']:.4f}), and the whole loop grows at up to "
        f"{max(x.growth_rate for x in cl('paper3x_g25').zoom):+.0f} 1/s. tau_o is kicked, "
        "and after that the coupled mode keeps growing until the burst at "
        f"{f25['burst_s']:.1f} s. With gamma 20 the same corner kicks the self-motion too (up "
        f"to {f20['v_null_max']:.0f} rad/s), but the loop grows in only "
        f"{_pct(f20['share_up'])} of the samples, and the run holds (tracking max "
        f"{f20['tracking_max_mm']:.1f} mm).",
        "- **The same states under other designs** (table below). At the states of the paper "
        f"run with gamma 40, gamma 20 grows in {_pct(d40['gamma 20']['share_up'])} of the "
        f"samples, against {_pct(d40['run']['share_up'])} for the run's own gamma 40. With "
        f"joint damping 0.3 it grows in {_pct(damped.get('share_up', math.nan))}, and its "
        f"oscillatory mode in only {_pct(damped.get('share_osc_up', math.nan))}. The PID loop "
        f"alone, with no avoidance, grows at {_pct(floor[0]['share_up'])}, "
        f"{_pct(floor[1]['share_up'])} and {_pct(floor[2]['share_up'])} of the three bursting "
        f"runs' states (max rho {max(f['max_rho'] for f in floor):.4f}), and its oscillatory "
        f"mode at {_pct(max(f['share_osc_up'] for f in floor))}. These are the self-motion's own "
        "frozen-time modes of a fast-moving, sometimes saturated arm. No avoidance design "
        "removes them without giving the self-motion a stiffness. A check that a new design "
        "stays below one at these states should therefore test its oscillatory mode, and its "
        "rho against this floor, not rho against one.",
        "- **Start-up.** In every run rho reaches "
        f"{min(g(k)['startup_max_rho'] for k in by):.3f}-"
        f"{max(g(k)['startup_max_rho'] for k in by):.3f} between 1 and 3 s. The flow starts at "
        "1 s, while the arm still moves from its saturated start. The growing mode is real "
        "(paper run, gamma 40, at its largest: participation "
        + " ".join(f"{k} {100 * v:.0f}" for k, v in p40["startup_part"].items())
        + " %), and the tracking error stays below "
        f"{max(g(k)['startup_err_max_mm'] for k in by):.1f} mm.",
        "- **Switches.** Held states appear in "
        f"{_pct(p40['held'])} of the samples after {WRITING:g} s of the paper run with gamma "
        "40: q_I while a torque saturates, and a tau_o component frozen by the flow's "
        "anti-windup. Each adds an exact eigenvalue 1 and is left out of rho. A "
        "finite-difference column straddles a switch in "
        f"{_pct(max(g(k)['kinked'] for k in by))} of the samples at most (one run). Of those "
        f"samples, {sum(g(k)['kinked_unsaturated'] for k in by)} have no saturated torque, and "
        "the kinked columns are those of "
        + ", ".join(sorted({b for k in by for b in g(k)["kinked_blocks"]}) or ["none"])
        + (": the flow's conditional integration, or its bound, at a saturated instant."
           if {b for k in by for b in g(k)["kinked_blocks"]} == {"tau_o"} else "."),
    ]


def write_report(out: Path, every: float) -> None:
    """docs/stability.md and the figures."""
    img = out / "img"
    cases = []
    for stem, label, scen, sets, evals in report_cases():
        w0 = time.perf_counter()
        case = analyze(label, apply_sets(base_scenario(scen), sets), every, evals)
        tb = burst_time(case)
        if tb is not None:
            zoom(case, tb - 1.5, tb)
        figure(case, img / f"stability_{stem}.png")
        cases.append((stem, scen, sets, evals, case, summary(case)))
        print(f"{label}: {time.perf_counter() - w0:.0f} s", file=sys.stderr, flush=True)
    cmd = f"python benchmarks/loop_stability.py --report --every {every:g}"
    lines = [INTRO.format(cmd=cmd, every=every, tol=TOL), "## Summary", "",
             f"Between {WRITING:g} s (the writing starts) and the burst (the first tracking "
             "error above 15 mm), or the end:", "",
             "| run | collided | tracking max [mm] | burst [s] | growing samples | "
             "growing intervals [s] | made by the couplings | dominant mode when growing: "
             "participation [%], median f, null share q | fastest rate [1/s] | start-up "
             "(1-3 s) max rho |", "|---|---|---|---|---|---|---|---|---|---|"]
    for _stem, _scen, _sets, _evals, case, s in cases:
        p = s["participation_up"]
        mode = ("-" if not p else
                " ".join(f"{k} {100 * v:.0f}" for k, v in p.items()) +
                f", {s['f_up']:.2f} Hz ({_pct(s['share_osc_up'])} oscillatory), "
                f"{s['null_up']:.2f}")
        tb = "-" if s["burst_s"] is None else f"{s['burst_s']:.1f}"
        lines.append(
            f"| {case.label} | {'yes' if s['collided'] else 'no'} | "
            f"{s['tracking_max_mm']:.1f} | {tb} | {_pct(s['share_up'])} of {s['n_window']} | "
            f"{_intervals(s['intervals'])} | {_pct(s['coupled'])} | {mode} | "
            f"{s['max_rate']:+.1f} | {s['startup_max_rho']:.4f} |")
    lines += findings({c[0]: (c[4], c[5]) for c in cases})
    lines += ["", "The same states under other designs, over the same window:", "",
              "| run | loop evaluated at the run's states | max rho | growing samples | "
              "samples with the osc mode growing |", "|---|---|---|---|---|"]
    for _stem, _scen, _sets, _evals, case, s in cases:
        for name, d in s["designs"].items():
            who = "the run's own" if name == "run" else name
            lines.append(f"| {case.label} | {who} | {d['max_rho']:.5f} | "
                         f"{_pct(d['share_up'])} | {_pct(d['share_osc_up'])} |")
    lines.append("")
    for stem, scen, sets, evals, case, s in cases:
        cmd = f"python benchmarks/loop_stability.py --scenario {scen} --every {every:g}"
        cmd += "".join(f" --set {x}" for x in sets)
        cmd += "".join(f" --eval \"{n}\" {' '.join(v)}" for n, v in evals)
        lines += [f"## {case.label}", "", f"`{cmd}`", "",
                  f"![{case.label}](img/stability_{stem}.png)", ""]
        first = s["first_osc"]
        if first is not None:
            o = first.oscillatory
            lines += [f"The oscillatory mode first grows after {WRITING:g} s at "
                      f"t = {first.t:.1f} s: abs(lambda) = {o.modulus:.5f} "
                      f"({o.growth_rate:+.2f} 1/s), {o.frequency_hz:.2f} Hz, participation "
                      f"{_part(o)} %, null share of q/v {o.null_share['q']:.2f}/"
                      f"{o.null_share['v']:.2f}. Samples around it:", "",
                      table(case, _rows_near(case.designs["run"], first.t, 2, 6)), ""]
        else:
            ls = case.designs["run"]
            lines += [f"The oscillatory mode does not grow after {WRITING:g} s. Samples "
                      "along the run:", "",
                      table(case, list(range(0, len(ls), max(1, len(ls) // 12)))), ""]
        z = s.get("zoom")
        if z:
            fp = "never" if z["first_plant_up"] is None else f"from {z['first_plant_up']:.2f} s"
            lines += [f"The last 1.5 s before the burst, every 0.02 s ({z['t0']:.2f} to "
                      f"{z['t1']:.2f} s): growing in {_pct(z['share_up'])} of the samples, "
                      f"max rho {z['max_rho']:.4f}; made by the couplings in "
                      f"{_pct(z['coupled'])} of the growing ones; the plant block alone "
                      f"reaches {z['max_plant']:.4f} ({fp}), the S block {z['max_S']:.4f}; "
                      f"a torque saturates in {_pct(z['saturated'])} of the samples. "
                      f"From {case.zoom[z['onset']].t:.2f} s on, 80 % of the samples grow; "
                      "around that instant:", "",
                      table(case, list(range(max(0, z["onset"] - 3),
                                             min(len(case.zoom), z["onset"] + 10))),
                            zoomed=True), ""]
        lines += [f"Wall time: run {case.wall.get('run', 0):.0f} s, linearization at "
                  f"{len(case.samples)} states {case.wall.get('linearize', 0):.0f} s.", ""]
    (out / "stability.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(out / "stability.md")


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    ap = argparse.ArgumentParser(description="The loop's local growth rate along a run.")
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
    print(table(case, range(len(case.samples)), md=False))
    s = summary(case)
    print(f"\ncollided {s['collided']}, tracking max {s['tracking_max_mm']:.1f} mm, burst "
          f"{s['burst_s']}, growing after {WRITING:g} s at {_intervals(s['intervals'], 12)}")
    for name, d in s["designs"].items():
        print(f"  {name}: max rho {d['max_rho']:.5f}, growing in {_pct(d['share_up'])} of "
              f"the samples, osc mode growing in {_pct(d['share_osc_up'])}")
    if args.fig:
        print(figure(case, args.fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
