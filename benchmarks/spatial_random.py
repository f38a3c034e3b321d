"""Random spheres against the Panda writing on its board: the spatial settings compared.

    python benchmarks/spatial_random.py --seed 1 --count 20 [--jobs 2] [--set KEY=VALUE ...]
    python benchmarks/spatial_random.py --seed 1 --count 20 --feasibility

Each draw keeps scenarios/spatial/panda-board.toml's task and camera and replaces its
obstacle by one sphere (radius 30-50 mm) on a straight path (0.6 m, at 5-15 cm/s, in a
random direction, 0-45 degrees from the horizontal) that passes, at a random instant in
[5, 15] s, within about half its radius of a random point of one of the Panda's links on
the PID-only run's posture of that instant, farther than 0.15 m from the tool point (the
tip cannot leave its path: a sphere on the hand is not avoidable). A draw is kept when the PID-only run collides
(the draw is then a test of avoidance) and the sphere stays in the stereo pair's view.
A kept draw is labelled feasible when, at the PID-only run's
deepest instant, some sampled posture that keeps the tip within 1.5 rad of the PID-only
posture is 10 mm clear (:func:`sampled_best`: one instant, so a draw labelled feasible may
still need a path no controller finds in time; one labelled infeasible has no such
posture nearby at that instant). Each kept draw is run with the shipped spatial settings and with each ``--set`` variant
(gradient_flow options over the preset), and the success counted by the suite's rule:
no collision, clearance at least 10 mm (as issue 10 asks of the spatial scenarios), the
tracking of the planar suite's rule, joints and torques inside their limits. The draws
come from the seed and the draw's number alone.
"""

from __future__ import annotations

import argparse
import copy
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from wholearm import scenario
from wholearm.exceptions import WholearmError

#: [m] points this near the tool point are not aimed at: the tip cannot leave its path
HAND = 0.15

BASE = Path(__file__).resolve().parent.parent / "scenarios" / "spatial" / "panda-board.toml"


def base() -> dict:
    return tomllib.loads(BASE.read_text(encoding="utf-8"))


def nominal() -> tuple[np.ndarray, np.ndarray, object]:
    """The PID-only run without obstacles: times and link points ``(N, L + 1, 3)``."""
    raw = base()
    raw["obstacle"] = []
    raw["controller"] = {"avoidance": "none"}
    sim = scenario.build(scenario.resolve(raw))
    a = sim.run().arrays
    pts = np.array([sim.robot.link_points(q) for q in a["q"][::10]])
    return a["t"][::10], pts, sim.robot


def draw(seed: int, number: int, t: np.ndarray, pts: np.ndarray) -> dict:
    """Scenario ``number`` of ``seed``: panda-board with one random sweeping sphere."""
    rng = np.random.default_rng([seed, number])
    raw = base()
    raw["name"] = f"panda-random-{seed}-{number:03d}"
    r = float(rng.uniform(0.03, 0.05))
    tc = float(rng.uniform(5.0, 15.0))
    k = int(np.searchsorted(t, tc))
    while True:  # a point of the arm (a segment from point link to link + 1), not its hand
        link = int(rng.integers(1, pts.shape[1] - 1))
        p = pts[k, link] + rng.uniform() * (pts[k, link + 1] - pts[k, link])
        if np.linalg.norm(p - pts[k, -1]) > HAND:
            break
    p = p + rng.normal(size=3) * (0.25 * r)  # within about half a radius
    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(0, np.pi / 4) * rng.choice([-1, 1])
    u = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    speed, half = float(rng.uniform(0.05, 0.15)), 0.3
    dt = half / speed
    raw["obstacle"] = [{"radius": r, "waypoints": [[tc - dt, *(p - half * u)],
                                                    [tc + dt, *(p + half * u)]]}]
    return raw


def run(raw: dict, over: dict | None) -> dict:
    raw = copy.deepcopy(raw)
    if over is None:
        raw["controller"] = {"avoidance": "none"}
    else:
        raw["controller"]["gradient_flow"].update(over)
    sim = scenario.build(scenario.resolve(raw))
    return sim.run().metrics


def success(m: dict) -> bool:
    from wholearm.suite.report import verdict

    ok, _ = verdict(m)
    return bool(ok and m["min_clearance_m"] is not None and m["min_clearance_m"] >= 0.01)


def job(args) -> tuple[int, list]:
    seed, number, t, pts, variants = args
    raw = draw(seed, number, t, pts)
    try:
        pid = run(raw, None)
    except WholearmError as exc:  # e.g. the sphere leaves the stereo pair's view
        return number, [f"skipped: {exc}"]
    if not pid["collided"]:
        return number, ["no collision without avoidance"]
    fe = sampled_best(seed, number, t, pts)
    out = [fe is not None and fe[1] >= 0.01]  # a posture 10 mm clear exists at the instant
    for over in variants:
        m = run(raw, over)
        out.append((success(m), m["min_clearance_m"], m["tracking_max_m"]))
    return number, out


def sampled_best(seed: int, number: int, t: np.ndarray, pts: np.ndarray,
                 samples: int = 300, reach: float = 1.5) -> tuple[float, float] | None:
    """A one-instant feasibility check of a draw: at the PID-only run's deepest instant,
    the PID-only clearance and the best clearance of ``samples`` postures that put the tip
    where the PID-only run has it, within ``reach`` rad of its posture (random starts,
    damped least-squares steps on the tip); None when the draw is not kept. It looks at one
    instant only, so a draw can pass it and still need a path no controller finds in time.
    """
    import pinocchio as pin

    from wholearm.distance import WholeArmDistance

    raw = draw(seed, number, t, pts)
    raw["controller"] = {"avoidance": "none"}
    try:
        sim = scenario.build(scenario.resolve(raw))
    except WholearmError:
        return None
    a = sim.run().arrays
    robot = sim.robot
    model, data = robot.model, robot.model.createData()
    dist = WholeArmDistance(robot)
    radii = np.asarray(a["obstacle_radius"], float)
    c = np.array([dist.query(o, radii, q=q, gradient=False).min
                  for q, o in zip(a["q"][::10], a["obstacle_true"][::10], strict=True)])
    k = 10 * int(np.argmin(c))
    if c.min() >= 0:
        return None
    q0, x, obs = a["q"][k], a["x_slave"][k], a["obstacle_true"][k]
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    rng = np.random.default_rng([seed, number, 1])
    best = -np.inf
    for _ in range(samples):
        q = q0 + rng.uniform(-reach, reach, model.nq)
        for _ in range(40):
            pin.framesForwardKinematics(model, data, q)
            e = x - data.oMf[robot.tip_id].translation
            if np.linalg.norm(e) < 1e-5:
                break
            J = pin.computeFrameJacobian(model, data, q, robot.tip_id,
                                         pin.LOCAL_WORLD_ALIGNED)[:3]
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(3), e)
        if np.linalg.norm(e) > 1e-4 or np.any(q < lo) or np.any(q > hi) or \
                np.abs(q - q0).max() > reach:
            continue
        best = max(best, dist.query(obs, radii, q=q, gradient=False).min)
    return float(c.min()), float(best)


def parse(sets: list[str]) -> dict:
    over = {}
    for s in sets:
        k, v = s.split("=", 1)
        over[k] = tomllib.loads(f"v = {v}")["v"]
    return over


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], dest="sets",
                    help="a variant: KEY=VALUE[,KEY=VALUE...] (gradient_flow options)")
    ap.add_argument("--feasibility", action="store_true",
                    help="print each kept draw's one-instant sampled-posture check instead")
    a = ap.parse_args()
    if a.feasibility:
        t, pts, _ = nominal()
        for i in range(a.count):
            r = sampled_best(a.seed, i, t, pts)
            if r is not None:
                print(f"{i:3d}: PID-only {1e3 * r[0]:6.1f} mm; best sampled posture "
                      f"within 1.5 rad {1e3 * r[1]:6.1f} mm", flush=True)
        return
    variants = [{}] + [parse(v.split(",")) for v in a.sets]
    names = ["shipped"] + a.sets
    t, pts, _ = nominal()
    wins = [0] * len(variants)
    wins_f = [0] * len(variants)
    kept = n_feas = 0
    with ProcessPoolExecutor(a.jobs) as ex:
        for number, res in ex.map(job, [(a.seed, i, t, pts, variants)
                                        for i in range(a.count)]):
            if isinstance(res[0], str):
                print(f"{number:3d}: {res[0]}", flush=True)
                continue
            kept += 1
            feasible, res = res[0], res[1:]
            n_feas += feasible
            cells = "  ".join(f"{'ok ' if ok else 'NO '} {1e3 * c:6.1f} mm {1e3 * tr:5.1f} mm"
                              for ok, c, tr in res)
            print(f"{number:3d}: {'feasible  ' if feasible else 'infeasible'}  {cells}",
                  flush=True)
            for i, (ok, _, _) in enumerate(res):
                wins[i] += ok
                wins_f[i] += ok and feasible
    print(f"\nseed {a.seed}: {kept} of {a.count} draws collide without avoidance; {n_feas} of "
          "them have a posture 10 mm clear at the deepest instant (within 1.5 rad)")
    for name, w, wf in zip(names, wins, wins_f, strict=True):
        print(f"  {name}: {w} of {kept} succeed; {wf} of the {n_feas}")


if __name__ == "__main__":
    main()
