"""A suite run's verdicts and ``suite.md``.

Success, the failure causes, and what the flow did before a collision.

**Success** (the paper's claims as the README states them): no collision, tracking rms at
most :data:`TRACKING_RMS_MAX_M` and maximum at most :data:`TRACKING_MAX_MAX_M` after
``settle_s``, joints inside their limits (``joints_inside_limits``) and torques inside their
limits (``torques_inside_limits``), all from the run folder's ``metrics.json``, in a run
that completed.

**Failure causes**, in this order (``failure`` is the first that applies, ``failures`` all
of them): ``error`` (the run did not complete: a non-finite state, a method that raised;
no other cause is judged then), ``collision``, ``tracking burst`` (rms or maximum above its
bound), ``joint limit``, ``torque limit``.

**Collision classes** (:func:`collision_class`), from the run's ``tau_o``, ``v`` and the
true clearance, before the collision time t_c (the first instant with a clearance <= 0):

* ``unstable``: a growing oscillation. Either the joint velocity, as the rms of |v| over
  0.5 s windows (0.1 s apart), reaches at least :data:`UNSTABLE_V_RMS` rad/s in the last
  1.5 s, at least :data:`UNSTABLE_GROWTH` times its median over [t_c - 5 s, t_c - 2 s],
  while the most active joint reverses at least :data:`UNSTABLE_REVERSALS` times in the
  last 2 s (counting swings beyond +-0.1 rad/s); or tau_o swings, in the last 2 s, at
  least :data:`UNSTABLE_REVERSALS` times across its mean by at least
  :data:`UNSTABLE_TAU_SWING` of the joint's effort limit peak to peak (each swing passes
  beyond +-``UNSTABLE_TAU_SWING / 2`` about the mean).
* ``stuck``: the flow's drive stays near zero while the clearance falls. The window runs
  from the last instant with a clearance >= :data:`APPROACH_CLEARANCE_M` (at most 5 s and
  at least 0.5 s before t_c) to t_c. Over it, in 0.1 s steps h, the drive is
  ``sum |d tau_o + leak * h * tau_o| / tau_max`` for each joint, with ``leak`` the
  method's ``tau_o_leak`` (0 if it has none; plus ``relative_leak * gamma`` for the
  Levenberg-Marquardt flow, :func:`flow_leak`); for the gradient flow
  ``tau_o' = -gamma grad - leak tau_o``, so this is the integral of gamma |grad| over the
  window, in units of the effort limit. ``stuck`` when its largest joint value is below
  :data:`STUCK_DRIVE`. With avoidance "none" every collision is ``stuck``.
* ``too slow``: any other collision: the flow responded, without oscillating, and the
  obstacle still reached the arm.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

TRACKING_RMS_MAX_M = 0.003
TRACKING_MAX_MAX_M = 0.015
CAUSES = ("collision", "tracking burst", "joint limit", "torque limit", "error")
COLLISION_CLASSES = ("stuck", "unstable", "too slow")

UNSTABLE_V_RMS = 1.0  # [rad/s]
UNSTABLE_GROWTH = 3.0
UNSTABLE_REVERSALS = 4
UNSTABLE_TAU_SWING = 0.25  # fraction of the effort limit
REVERSAL_BAND = 0.1  # [rad/s] hysteresis of a velocity reversal
APPROACH_CLEARANCE_M = 0.05
STUCK_DRIVE = 0.05  # fraction of the effort limit

#: Columns that :func:`classify` adds to a row.
VERDICT_COLUMNS = ("success", "failure", "failures", "collision_class", "pre_drive",
                   "pre_v_rms_early", "pre_v_rms_late", "pre_v_reversals",
                   "pre_tau_o_swings")


def verdict(metrics: dict) -> tuple[bool, list[str]]:
    """Success and the failure causes (in the order of :data:`CAUSES`) from metrics.json."""
    if not metrics.get("completed", False):
        return False, ["error"]
    causes = []
    if metrics.get("collided"):
        causes.append("collision")
    rms, mx = metrics.get("tracking_rms_m"), metrics.get("tracking_max_m")
    if rms is None or mx is None or rms > TRACKING_RMS_MAX_M or mx > TRACKING_MAX_MAX_M:
        causes.append("tracking burst")
    if not metrics.get("joints_inside_limits", False):
        causes.append("joint limit")
    if not metrics.get("torques_inside_limits", False):
        causes.append("torque limit")
    return not causes, causes


def _window_rms(t: np.ndarray, x: np.ndarray, t0: float, t1: float, width: float = 0.5,
                every: float = 0.1) -> np.ndarray:
    """The rms of |x| (rows) over windows of ``width`` ending in [t0, t1], ``every`` apart."""
    out = []
    for te in np.arange(max(t0, t[0] + width), t1 + 1e-9, every):
        sel = (t > te - width) & (t <= te)
        if np.any(sel):
            out.append(math.sqrt(float(np.mean(np.sum(x[sel] ** 2, axis=1)))))
    return np.asarray(out)


def _reversals(x: np.ndarray, band: float) -> int:
    """Sign changes of x counted with hysteresis: each swing must pass beyond +-band."""
    n, side = 0, 0
    for s in np.where(x > band, 1, np.where(x < -band, -1, 0)):
        if s and s != side:
            if side:
                n += 1
            side = s
    return n


def collision_features(arrays: dict, t_c: float, clearance: np.ndarray, tau_max: np.ndarray,
                       leak: float | np.ndarray) -> dict:
    """The quantities :func:`collision_class` reads (module docstring).

    Args:
        arrays: a run's arrays (``t``, ``v``, ``tau_o``).
        t_c: collision time [s].
        clearance: the smallest true clearance at each instant ``(N,)`` [m] (NaN where not
            computed).
        tau_max: effort limits ``(n,)`` [N m].
        leak: the method's ``tau_o_leak`` [1/s], a number or one per joint (0 if none).
    """
    t, v, tau = arrays["t"], arrays["v"], arrays["tau_o"]
    early = _window_rms(t, v, t_c - 5.0, t_c - 2.0)
    late = _window_rms(t, v, t_c - 1.5, t_c)
    r_early = float(np.median(early)) if len(early) else 0.0
    r_late = float(late.max()) if len(late) else 0.0
    last = (t >= t_c - 2.0) & (t <= t_c)
    rev = 0
    swings = 0
    if np.any(last):
        vj = v[last]
        j = int(np.argmax(np.sqrt(np.mean(vj**2, axis=0))))
        rev = _reversals(vj[:, j], REVERSAL_BAND)
        tj = tau[last] - tau[last].mean(axis=0)
        swings = max(_reversals(tj[:, k] / tau_max[k], UNSTABLE_TAU_SWING / 2)
                     for k in range(tau.shape[1]))
    # The approach window and the flow's drive over it.
    before = (t < t_c) & np.isfinite(clearance)
    far = before & (clearance >= APPROACH_CLEARANCE_M)
    t_w = float(t[far][-1]) if np.any(far) else t_c - 5.0
    t_w = min(max(t_w, t_c - 5.0), t_c - 0.5)
    k0, k1 = np.searchsorted(t, [max(t_w, t[0]), t_c])
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.002
    stride = max(1, int(round(0.1 / dt)))
    ks = np.arange(k0, max(k1, k0 + 1), stride)
    drive = 0.0
    if len(ks) > 1:
        d = np.diff(tau[ks], axis=0) + leak * (stride * dt) * tau[ks[:-1]]
        drive = float(np.max(np.sum(np.abs(d), axis=0) / tau_max))
    return {"pre_drive": drive, "pre_v_rms_early": r_early, "pre_v_rms_late": r_late,
            "pre_v_reversals": rev, "pre_tau_o_swings": swings}


def flow_leak(opts, shape: tuple[int, ...]) -> np.ndarray:
    """The leak ``(n,)`` [1/s] a method's tau_o decays by with no drive, from its options
    table: ``tau_o_leak`` (a number or one per joint; 0 if none), plus ``relative_leak *
    gamma`` for the Levenberg-Marquardt flow, whose update is ``tau_o' = gamma (dtau -
    kappa tau_o) - leak tau_o`` (0 for a table that is not one, or an entry that is not a
    number)."""
    if not isinstance(opts, dict):
        return np.zeros(shape)

    def per_joint(value) -> np.ndarray:
        try:
            return np.broadcast_to(np.asarray(value, float), shape).copy()
        except (TypeError, ValueError):
            return np.zeros(shape)

    leak = per_joint(opts.get("tau_o_leak", 0.0))
    if opts.get("flow") == "levenberg-marquardt":
        leak += per_joint(opts.get("relative_leak", 0.0)) * per_joint(opts.get("gamma", 0.0))
    return leak


def collision_class(f: dict) -> str:
    """``unstable``, ``stuck`` or ``too slow`` from :func:`collision_features`."""
    grows = (f["pre_v_rms_late"] >= UNSTABLE_V_RMS
             and f["pre_v_rms_late"] >= UNSTABLE_GROWTH * max(f["pre_v_rms_early"], 1e-3)
             and f["pre_v_reversals"] >= UNSTABLE_REVERSALS)
    if grows or f["pre_tau_o_swings"] >= UNSTABLE_REVERSALS:
        return "unstable"
    if f["pre_drive"] < STUCK_DRIVE:
        return "stuck"
    return "too slow"


def classify(scenario: dict, arrays: dict, metrics: dict) -> dict:
    """The verdict columns (:data:`VERDICT_COLUMNS`) of one run folder's contents."""
    ok, causes = verdict(metrics)
    row = {"success": ok, "failure": causes[0] if causes else None,
           "failures": "+".join(causes) if causes else None, "collision_class": None}
    if "collision" in causes and metrics.get("collision_time_s") is not None:
        from ..metrics import clearances
        from ..robot import load_robot

        r = scenario.get("robot", {})
        robot = load_robot(r.get("model", "planar3r"), gravity=r.get("gravity", (0, -9.81, 0)),
                           armature=r.get("armature", 0.0), tip_frame=r.get("tip_frame"),
                           link_frames=r.get("link_frames"), task_axes=r.get("task_axes"))
        t_c = float(metrics["collision_time_s"])
        t = arrays["t"]
        sel = np.nonzero((t >= t_c - 5.5) & (t <= t_c))[0][::5]  # every 10 ms
        c = np.full(len(t), np.nan)
        if len(sel) and "obstacle_true" in arrays and len(arrays["obstacle_radius"]):
            cc = clearances(robot, arrays["q"][sel], arrays["obstacle_true"][sel],
                            arrays["obstacle_radius"], segments=arrays.get("obstacle_segment"))
            c[sel] = cc.min(axis=(1, 2))
        ctl = scenario.get("controller", {})
        opts = ctl.get(str(ctl.get("avoidance", "none")).replace("-", "_"), {})
        leak = flow_leak(opts, robot.effort_limit.shape)
        f = collision_features(arrays, t_c, c, robot.effort_limit, leak)
        row.update(f)
        row["collision_class"] = collision_class(f)
    return row


# -- suite.md -----------------------------------------------------------------------------
def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.1f} %" if b else "-"


def _names(rows: list[dict], limit: int = 12) -> str:
    names = [str(r["scenario"]) for r in rows]
    return ", ".join(names[:limit]) + (f", ... ({len(names) - limit} more)"
                                       if len(names) > limit else "")


def markdown(rows: list[dict], index: list[dict], meta: dict) -> str:
    """The text of ``suite.md`` (module docstring for the rules it states).

    Args:
        rows: the finished rows of suite.csv.
        index: the suite's index rows.
        meta: ``suite``, ``method``, ``overrides`` (text), ``selection`` ("counted" or
            "all"), ``run``, ``skipped``, ``interrupted`` (counts), ``wall_s``.
    """
    counted_idx = [r for r in index if r.get("counted")]
    n_triv = sum(1 for r in index if r.get("trivial"))
    n_inf = sum(1 for r in index if not r.get("feasible"))
    counted = [r for r in rows if r.get("counted")]
    succ = [r for r in counted if r.get("success")]
    lines = [
        f"# Suite run: `{meta['method']}` on `{meta['suite']}`",
        "",
        f"- method: `{meta['method']}`; overrides: {meta['overrides'] or 'none'}",
        f"- suite: {len(index)} scenarios; {len(counted_idx)} counted (feasible and not "
        f"trivial), {n_triv} trivial, {n_inf} infeasible",
        f"- runs: {len(rows)} finished ({meta['selection']} scenarios), "
        f"{meta.get('skipped', 0)} of them read from earlier complete runs"
        + (f"; **{meta['interrupted']} interrupted or not started: this table is partial**"
           if meta.get("interrupted") else ""),
        f"- wall time: {meta.get('wall_s', 0.0):.0f} s",
        "",
        f"**Success: {len(succ)} of {len(counted)} counted scenarios "
        f"({_pct(len(succ), len(counted))}).**",
        "",
    ]
    if len(counted) < len(counted_idx):
        lines += [f"({len(counted_idx) - len(counted)} counted scenarios have no finished "
                  "row yet.)", ""]
    others = [r for r in rows if not r.get("counted")]
    if others:
        for label, sel in (("trivial", [r for r in others if r.get("trivial")]),
                           ("infeasible", [r for r in others if not r.get("feasible")])):
            if sel:
                s = sum(1 for r in sel if r.get("success"))
                lines.append(f"- also run, {label}: {s} of {len(sel)} succeed "
                             f"({_pct(s, len(sel))})")
        lines.append("")
    lines += ["## Failures by cause (counted scenarios)", "",
              "| cause | count | scenarios |", "|---|---|---|"]
    failed = [r for r in counted if not r.get("success")]
    for cause in CAUSES:
        sel = [r for r in failed if r.get("failure") == cause]
        lines.append(f"| {cause} | {len(sel)} | {_names(sel)} |")
        if cause == "collision":
            for cls in COLLISION_CLASSES:
                sc = [r for r in sel if r.get("collision_class") == cls]
                lines.append(f"| - {cls} | {len(sc)} | {_names(sc)} |")
    lines += ["", "`failure` is the first cause in this order; a scenario with several "
              "causes lists them all in suite.csv's `failures`.", ""]
    if failed:
        lines += ["## Failed counted scenarios", "",
                  "| scenario | failures | class | min clearance [mm] | tracking rms / max [mm] "
                  "| task | obstacles |", "|---|---|---|---|---|---|---|"]
        for r in failed:
            mc = r.get("min_clearance_m")
            rms, mx = r.get("tracking_rms_m"), r.get("tracking_max_m")
            lines.append(
                f"| {r['scenario']} | {r.get('failures') or ''} | "
                f"{r.get('collision_class') or ''} | "
                f"{'' if mc is None else f'{mc * 1e3:.1f}'} | "
                f"{'' if rms is None else f'{rms * 1e3:.2f}'} / "
                f"{'' if mx is None else f'{mx * 1e3:.1f}'} | "
                f"{r.get('path_kind', '')} | {r.get('motion_kinds', '')} |")
        lines.append("")
    lines += [
        "## Rules",
        "",
        f"- **Success**: no collision, tracking rms <= {TRACKING_RMS_MAX_M * 1e3:g} mm and "
        f"maximum <= {TRACKING_MAX_MAX_M * 1e3:g} mm after settle_s, joints inside their "
        "limits, torques inside their limits, in a run that completed (metrics.json).",
        "- **Causes**, first applicable: error (the run did not complete), collision, "
        "tracking burst (rms or maximum above its bound), joint limit, torque limit.",
        "- **Collision classes**, from the run before the collision time t_c:",
        f"  - *unstable*: the 0.5 s-window rms of |v| reaches >= {UNSTABLE_V_RMS:g} rad/s in "
        f"the last 1.5 s, >= {UNSTABLE_GROWTH:g}x its median over [t_c - 5, t_c - 2] s, with "
        f">= {UNSTABLE_REVERSALS} reversals of the most active joint in the last 2 s "
        f"(swings beyond +-{REVERSAL_BAND:g} rad/s); or tau_o swings >= "
        f"{UNSTABLE_REVERSALS} times across its mean by >= {UNSTABLE_TAU_SWING:g} of the "
        "effort limit in the last 2 s.",
        f"  - *stuck*: over the approach (from the last instant with clearance >= "
        f"{APPROACH_CLEARANCE_M * 1e3:g} mm, 0.5-5 s before t_c), the flow's drive "
        "sum |d tau_o + leak h tau_o| / tau_max (0.1 s steps h, leak = the method's "
        "tau_o_leak, else 0, plus relative_leak gamma for the Levenberg-Marquardt flow; for "
        f"the first-order flow the integral of gamma |grad|) stays below "
        f"{STUCK_DRIVE:g} on every joint.",
        "  - *too slow*: any other collision.",
        "",
    ]
    return "\n".join(lines)


def write_report(path: str | Path, rows: list[dict], index: list[dict], meta: dict) -> Path:
    """Write ``suite.md`` (through a temporary file renamed into place)."""
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(markdown(rows, index, meta), encoding="utf-8")
    os.replace(tmp, path)
    return path
