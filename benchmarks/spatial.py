"""The spatial scenarios (scenarios/spatial/) and the variants of their settings.

    python benchmarks/spatial.py            # about 10 min on 2 shared cores
    python benchmarks/spatial.py FILE ...   # those scenarios only
    python benchmarks/spatial.py --stereo   # the stereo pair's error at zero noise (10 s)
    python benchmarks/spatial.py --scan     # the sampled self-motion scan's cost (5 s)
    python benchmarks/spatial.py --step     # the 16-sphere Panda step, with and without
                                            # the broad phases, at rest and moving (1 min)

Prints one Markdown row per scenario and variant: collision, minimum clearance, tracking
after settling, the largest joint motion from q0 (the drift of what the task leaves free),
the smallest joint-limit margin, the largest |v| / velocity limit and the torque check.
"""

from __future__ import annotations

import copy
import sys
import tomllib
from pathlib import Path

import numpy as np

from wholearm import scenario

ROOT = Path(__file__).resolve().parent.parent / "scenarios" / "spatial"

VARIANTS = [
    ("PID only (avoidance = none)", None),
    ("shipped settings", {}),
    ("self_motion = 0 (no self-motion scan: the previous release)", {"self_motion": 0.0}),
    ("posture = 0", {"posture": 0.0}),
    ("posture = 0.2", {"posture": 0.2}),
    ("null_space_damping = 0 (and self_motion = 0: the scan's drive is the damping)",
     {"null_space_damping": 0.0, "self_motion": 0.0}),
    ("relative_leak = 0.5 (the planar preset's)", {"relative_leak": 0.5}),
    ("whole_arm_form = influence, alpha = 0.01", {"whole_arm_form": "influence",
                                                  "alpha": 0.01}),
]


def row(name: str, raw: dict) -> str:
    sim = scenario.build(scenario.resolve(raw))
    r = sim.run()
    m = r.metrics
    q = r.arrays["q"]
    vfrac = float(np.max(np.abs(r.arrays["v"]) / sim.robot.model.velocityLimit))
    clr = m["min_clearance_m"]
    return (f"| {name} | {'yes' if m['collided'] else 'no'} | "
            f"{'-' if clr is None else f'{1e3 * clr:.1f}'} | {1e3 * m['tracking_rms_m']:.2f} | "
            f"{1e3 * m['tracking_max_m']:.2f} | {np.abs(q - q[0]).max():.2f} | "
            f"{m['min_joint_margin_rad']:.2f} | {vfrac:.2f} | "
            f"{'yes' if m['torques_inside_limits'] else 'no'} |")


def main(files: list[str]) -> None:
    print("| scenario, variant | collided | min clearance [mm] | rms [mm] | max [mm] | "
          "drift [rad] | min joint margin [rad] | max \\|v\\|/limit | torques inside |")
    print("|---|---|---|---|---|---|---|---|---|")
    for f in files:
        base = tomllib.loads(Path(f).read_text())
        for label, over in VARIANTS:
            raw = copy.deepcopy(base)
            if over is None:
                raw["controller"] = {"avoidance": "none"}
            else:
                raw["controller"]["gradient_flow"].update(over)
            print(row(f"{base['name']}: {label}", raw), flush=True)


def step_costs() -> None:
    """The Panda's 16-sphere avoiding step [us], side by side in the same blocks: every
    pair computed in full (``far_field = 0``), the spatial settings (the far field, 0.1 m)
    and the influence form (pairs beyond d0 = 0.1 m skipped); at rest at q0 (the
    benchmark's state) and along a motion of up to 0.5 rad/s per joint, in which the far
    field computes the pairs that drift (at most far_budget a step)."""
    from wholearm.bench import PANDA_Q0, _side_by_side_us, panda_scenario
    from wholearm.controller import ControlInput

    q0 = np.array(PANDA_Q0)
    rng = np.random.default_rng(0)
    amp, w = rng.uniform(0.1, 0.3, 7), rng.uniform(1.0, 1.7, 7)
    fns = {}
    for form, over in (("all_pairs", {"far_field": 0.0}), ("spatial", {}),
                       ("influence", {"whole_arm_form": "influence", "alpha": 0.01,
                                      "far_field": 0.0})):
        for moving in (False, True):
            raw = panda_scenario(16)
            raw["controller"]["gradient_flow"].update(over)
            sim = scenario.build(scenario.resolve(raw))
            sim.controller.reset()
            obs = np.array([o.position(0.0) for o in sim.obstacles])
            radii = np.array([o.radius for o in sim.obstacles])
            robot, ctl, av = sim.robot, sim.controller.slave, sim.avoidance
            x_ref, zero = robot.tip_position(q0), np.zeros(robot.m)
            k = [0]

            def step(robot=robot, ctl=ctl, av=av, x_ref=x_ref, obs=obs, radii=radii,
                     moving=moving, k=k, dt=sim.dt):
                t = k[0] * dt if moving else 0.0
                k[0] += 1
                q, v = q0 + amp * np.sin(w * t), amp * w * np.cos(w * t) * moving
                u = ControlInput(10.0, robot.kinematics(q, v), x_ref, zero, zero, obs, radii)
                av.advance(u, ctl.compute(u, av.command(u)), dt)

            fns[f"panda_step_us_16_{form}_{'moving' if moving else 'rest'}"] = (step, 300)
    print({k: round(v, 1) for k, v in _side_by_side_us(fns, rounds=5).items()})


def scan_costs() -> None:
    """The sampled self-motion scan (``self_motion_space = "sampled"``) timed at one state
    per arm: at q0 with a 40 mm sphere 5 cm beside the elbow (the end of the Panda's
    fourth link, of the UR5's forearm), the reference on the tip; median of 5 scans."""
    import time

    from wholearm.robot import load_robot
    from wholearm.spatial_motion import SpatialScan

    for name, q0, link in (("erd:panda", (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785), 4),
                           ("erd:ur5", (0.0, -1.57, 1.57, -1.57, -1.57, 0.0), 2)):
        robot = load_robot(name)
        q = np.array(q0)
        sc = SpatialScan(robot)
        x, _ = sc.tip(q)
        obs, radii = np.array([robot.link_points(q)[link] + [0.0, 0.05, 0.0]]), np.array([0.04])
        took = []
        for _ in range(5):
            t0 = time.perf_counter()
            r = sc.scan(q, x, obs, radii)
            took.append(time.perf_counter() - t0)
        print(f"{name}: {r.samples} samples, {1e3 * float(np.median(took)):.1f} ms a scan "
              f"(clearance {1e3 * r.current:.1f} mm now, {1e3 * r.score:.1f} mm chosen)")


def stereo_accuracy() -> None:
    """The triangulation error at zero noise [mm], worst and median, over a grid of the
    workspace (x -0.1..0.9, y -0.5..0.5, z 0..0.9 m; radii 20-50 mm; the spheres both
    cameras see whole): the spatial scenarios' pair, and a pair 3 m up and 0.5 m apart."""
    from wholearm.camera import CameraConfig
    from wholearm.stereo import StereoCamera

    xs, ys, zs = np.linspace(-0.1, 0.9, 6), np.linspace(-0.5, 0.5, 6), np.linspace(0.0, 0.9, 5)
    pts = np.array(np.meshgrid(xs, ys, zs)).reshape(3, -1).T
    radii = np.resize([0.02, 0.035, 0.05], len(pts))
    for label, cfg in (("the scenarios' pair: 3.5 m up, 1.4 m apart",
                        dict(center=(0.3, 0.0, 0.3), distance=3.5, baseline=1.4)),
                       ("3 m up, 0.5 m apart", dict(center=(0.3, 0.0, 0.3), distance=3.0,
                                                    baseline=0.5))):
        cam = StereoCamera(CameraConfig(**cfg))
        seen = cam.in_view(pts, radii)
        err = [np.linalg.norm(cam.measure(cam.render(p[None], np.array([r])), p[None])[0] - p)
               for p, r in zip(pts[seen], radii[seen], strict=True)]
        print(f"{label}: {int(seen.sum())} of {len(pts)} grid points seen; error "
              f"{1e3 * max(err):.2f} mm at worst, {1e3 * float(np.median(err)):.2f} mm median")


if __name__ == "__main__":
    if sys.argv[1:] == ["--stereo"]:
        stereo_accuracy()
        sys.exit(0)
    if sys.argv[1:] == ["--scan"]:
        scan_costs()
        sys.exit(0)
    if sys.argv[1:] == ["--step"]:
        step_costs()
        sys.exit(0)
    main(sys.argv[1:] or [str(ROOT / n) for n in ("panda-board.toml", "ur5-table.toml",
                                                   "panda-eight.toml",
                                                   "ur5-forearm-sweep.toml")])
