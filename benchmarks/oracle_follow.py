"""Is a loss the choice's or the execution's? Each counted scenario is run with the
recommended flow whose self-motion target is taken from a plan made off line with the
obstacles' and the reference's true future (a perfect choice), and the outcome is set
beside the preset's.

    python benchmarks/oracle_follow.py SUITE_DIR [--runs RUN_DIR] [--only NAME ...]
        [--jobs 2] [--speed 1.5] [--lead 0.5] [--out OUT.csv]

The plan is the on-line planner's dynamic programme (``wholearm.self_motion.search_layers``,
"sum"; the same node cost: clearance capped at ``cap``, steep below ``floor``, the joint
margin, a cost of joint travel) over the whole run at 10 Hz layers from ``settle_s``, from
the PID-only posture at settling, each joint moving at most ``--speed`` rad/s, with
the true obstacle centres and the true reference at every layer; branch changes where the
elbow is within a step of straight, as the suite's oracle allows them. The flow is the
preset with ``self_motion_mode = "plan"``, its planner replaced by a lookup of that path
``--lead`` s ahead: the drive, the damping and the flow are the preset's own, so a
scenario that fails here fails for the execution, not for the choice.

``--foresight H`` asks less: the on-line planner (``self_motion_mode = "plan"``, horizon H,
no spread) replans every 0.1 s from where the arm is, with the reference held as on line,
but against the obstacles' true positions over the next H seconds
(``SelfMotionPlanner.plan_through``) in place of the Kalman estimate's constant-velocity
prediction: how far ahead a perfect prediction must reach. With ``--true-reference`` the
planner also knows the reference's future over its horizon (the postures of each layer
reach that layer's reference) instead of holding the present one.

``--runs`` is a suite run of the preset (``wholearm suite run``) whose outcomes are set
beside; ``--out`` keeps one row per scenario (written as each finishes).
"""

from __future__ import annotations

import argparse
import csv
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def offline_plan(s: dict, speed: float, rate_hz: float = 10.0, cap: float = 0.08,
                 floor: float = 0.015, steep: float = 10.0, per_rad: float = 0.05,
                 rad_to_m: float = 0.25, samples: int = 360):
    """The plan over the whole run with the true future: ``(t, path, clearance, nominal)``,
    the last being the PID-only run whose reference it reaches.

    It is the on-line planner's search (:meth:`SelfMotionPlanner.plan_through
    <wholearm.self_motion.SelfMotionPlanner.plan_through>`, no spread) with one layer
    every ``1 / rate_hz`` s from ``settle_s`` to the end, the true obstacle centres and the
    true reference at every layer, the oracle's joint limits (+-Q_STAR, inside the arm's
    own, which is checked), and branch changes where the
    elbow is within a step of straight, from the PID-only posture at settling."""
    from wholearm.planar import PlanarArm
    from wholearm.scenario import build_obstacles, robot_from_config
    from wholearm.self_motion import SelfMotionPlanner
    from wholearm.suite.oracle import Q_STAR, layer_times, nominal_run

    arm = PlanarArm.from_robot(robot_from_config(s["robot"]))
    if np.any(arm.lower > -Q_STAR) or np.any(arm.upper < Q_STAR):  # the oracle's limits
        raise ValueError("the offline plan keeps +-Q_STAR; this arm's own limits are "
                         "narrower (the oracle would take those)")
    nom = nominal_run(s)
    t = layer_times(s["settle_s"], s["duration"], rate_hz)
    k = np.clip(np.searchsorted(nom.t, t - 1e-9), 0, len(nom.t) - 1)
    obstacles = build_obstacles(s)
    radii = np.array([ob.radius for ob in obstacles])
    centers = np.array([[ob.position(float(ti)) for ob in obstacles] for ti in t])
    planner = SelfMotionPlanner(arm, samples=samples, q_limit=Q_STAR,
                                horizon=(len(t) - 1) / rate_hz, layer_dt=1.0 / rate_hz,
                                lead=0.0, max_joint_speed=speed, cap=cap, floor=floor,
                                steep=steep, rad_to_m=rad_to_m, per_rad=per_rad, spread=0.0,
                                branch_changes=True)
    assert planner.L == len(t), (planner.L, len(t))
    res = planner.plan_through(nom.q_at(s["settle_s"]), nom.x_ref[k][:, :2],
                               centers.reshape(len(t), len(radii), 3), radii)
    if res.path is None:
        raise RuntimeError("no admissible posture at settling")
    n = len(res.path)
    return t[:n], res.path, res.score, nom


class PathLookup:
    """Stands in for the planner: the offline path's posture ``lead`` s ahead."""

    def __init__(self, t: np.ndarray, path: np.ndarray, lead: float):
        self.t, self.path, self.lead, self.now, self.plans = t, path, lead, 0.0, 0

    def plan(self, q, x_ref, centers, velocities, radii):
        from wholearm.self_motion import PlanResult

        self.plans += 1
        i = int(np.clip(np.searchsorted(self.t, self.now + self.lead), 0, len(self.t) - 1))
        if self.now < self.t[0]:
            return PlanResult(None, self.t, None, None)
        return PlanResult(self.path, self.t, None, self.path[i])


class TrueFuture:
    """Stands in for the planner: its search against the obstacles' true future."""

    def __init__(self, planner, obstacles, clock: PathLookup, reference=None):
        self.planner, self.obstacles, self.clock = planner, obstacles, clock
        self.reference = reference  # (t, x_ref) of the whole run, or None: held

    def plan(self, q, x_ref, centers, velocities, radii):
        self.clock.plans += 1
        ts = self.clock.now + self.planner.times
        c = np.array([[ob.position(float(t)) for ob in self.obstacles] for t in ts])
        if self.reference is not None:
            t, xr = self.reference
            k = np.clip(np.searchsorted(t, ts - 1e-9), 0, len(t) - 1)
            x_ref = xr[k]
        return self.planner.plan_through(q, x_ref, c.reshape(len(ts), len(radii), 3), radii)


def one(job) -> dict:
    path, speed, lead, foresight, true_ref = job
    from wholearm.scenario import build, resolve
    from wholearm.suite.report import classify
    from wholearm.suite.runner import apply_overrides

    with open(path, "rb") as f:
        raw = tomllib.load(f)
    ov = {"controller.gradient_flow.self_motion_mode": "plan"}
    if foresight:
        ov.update({"controller.gradient_flow.plan_horizon_s": foresight,
                   "controller.gradient_flow.plan_spread": 0.0,
                   "controller.gradient_flow.plan_joint_speed": speed,
                   "controller.gradient_flow.plan_lead_s": lead})
    s = resolve(apply_overrides(raw, "gradient-flow", ov))
    t, p, c, nom = offline_plan(s, speed)
    reference = (nom.t, nom.x_ref) if true_ref else None
    from wholearm.objective import SelfMotionTerm
    from wholearm.scenario import build_obstacles

    look = PathLookup(t, p, lead)
    update = SelfMotionTerm.update
    obstacles = build_obstacles(s)

    def timed_update(self, ctx, now):  # the flow builds its terms again at reset
        if not foresight:
            self.planner = look
        elif not isinstance(self.planner, TrueFuture):
            self.planner = TrueFuture(self.planner, obstacles, look, reference)
        look.now = now
        return update(self, ctx, now)

    SelfMotionTerm.update = timed_update  # a worker's next scenario restores it first
    try:
        res = build(s).run()
    finally:
        SelfMotionTerm.update = update
    v = classify(s, res.arrays, res.metrics)
    m = res.metrics
    assert look.plans > 0, "the flow never asked for a plan"
    return {"scenario": os.path.basename(path)[:-5], "plan_min_clearance_mm":
            round(float(c.min()) * 1e3, 1), "success": bool(v.get("success")),
            "failure": v.get("failure"), "collision_class": v.get("collision_class"),
            "min_clearance_mm": round(float(m["min_clearance_m"]) * 1e3, 1),
            "tracking_max_mm": round(float(m["tracking_max_m"]) * 1e3, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--runs", default=None)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--speed", type=float, default=1.5)
    ap.add_argument("--lead", type=float, default=0.5)
    ap.add_argument("--foresight", type=float, default=0.0)
    ap.add_argument("--true-reference", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    with open(os.path.join(a.suite, "index.csv")) as f:
        names = [r["scenario"] for r in csv.DictReader(f) if r["counted"] == "true"]
    if a.only:
        names = [n for n in names if n in set(a.only)]
    preset = {}
    if a.runs:
        with open(os.path.join(a.runs, "suite.csv")) as f:
            preset = {r["scenario"]: r["success"] == "true" for r in csv.DictReader(f)}
    jobs = [(os.path.join(a.suite, n + ".toml"), a.speed, a.lead, a.foresight,
             a.true_reference)
            for n in names]
    rows = []
    out = open(a.out, "w", newline="") if a.out else None
    w = None
    with ProcessPoolExecutor(a.jobs) as ex:
        for r in ex.map(one, jobs):
            r["preset_success"] = preset.get(r["scenario"])
            rows.append(r)
            print(r, flush=True)
            if out:
                if w is None:
                    w = csv.DictWriter(out, list(r))
                    w.writeheader()
                w.writerow(r)
                out.flush()
    ok = sum(r["success"] for r in rows)
    clear = [r for r in rows if r["plan_min_clearance_mm"] >= 10]
    what = (f"true future over {a.foresight:g} s"
            + (" (the reference's too)" if a.true_reference else " (the reference held)")
            if a.foresight else "perfect choice")
    print(f"{what}: {ok} of {len(rows)} succeed; the plan keeps >= 10 mm in "
          f"{len(clear)}, of which {sum(r['success'] for r in clear)} succeed")
    if preset:
        both = [r for r in rows if r["preset_success"] is not None]
        print(f"the preset: {sum(bool(r['preset_success']) for r in both)} of {len(both)}; "
              f"won {sum(r['success'] and not r['preset_success'] for r in both)}, "
              f"lost {sum(r['preset_success'] and not r['success'] for r in both)}")


if __name__ == "__main__":
    main()
