"""The simulation loop: continuous plant, 500 Hz sampled controller, 10 Hz camera.

The loop is the controller's environment: the plant (1), the master, the camera and the
recording. Each control instant k (period T = 1 / rate_hz):

1. the master joint sample q_m[k] is read and mapped through the master's DK (3) and the
   workspace map to the reference x_ref;
2. the camera stream is advanced and the held obstacle measurement read;
3. :meth:`wholearm.runtime.Controller.step` computes the torque (5) with tau_o from the
   avoidance part, and integrates q_I and the avoidance state of the previous period;
4. the plant (1) is integrated over T with the torque held.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .avoidance.base import Avoidance
from .camera import Camera, CameraStream
from .exceptions import ParameterError, SimulationError, Terminated, WholearmError
from .mapping import WorkspaceMap
from .master import MasterDevice
from .metrics import compute_metrics, fallback_metrics, stale_metrics
from .obstacle import Obstacle, segments
from .plant import Plant
from .robot import Robot
from .runtime import Controller
from .stereo import StereoCamera
from .task import PenPath


@dataclass
class RunResult:
    """Arrays and metrics of one run; ``completed`` is False if it stopped early."""

    arrays: dict[str, np.ndarray]
    metrics: dict
    completed: bool
    error: str | None = None
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    #: The traceback of a failure that is not a :class:`WholearmError` (a bug, not an input).
    traceback: str | None = None
    #: "interrupted" or "terminated" when Ctrl-C or SIGTERM arrived after the last step,
    #: while the metrics were computed: the run is complete (its metrics too), and the
    #: command line still exits as a stopped run does.
    stopped: str | None = None


def failure_reason(exc: BaseException) -> str:
    """One line saying why a run stopped: the message, with the type for unforeseen errors."""
    msg = " ".join(str(exc).split())
    if isinstance(exc, WholearmError):
        return msg or type(exc).__name__
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


@dataclass(frozen=True)
class StepSnapshot:
    """What the loop holds at control instant k, before it computes that instant's torque.

    With the plant, the controller and the avoidance method of the run, this is enough to
    take the loop's step from that instant again (:mod:`wholearm.stability`): the state
    ``z = [q, v, q_int, avoidance_state]`` and the exogenous inputs held over the period.
    The camera stream and the master are not part of it (they are inputs, not states).
    """

    k: int
    t: float  # [s]
    q: np.ndarray  # (n,) [rad]
    v: np.ndarray  # (n,) [rad/s]
    q_int: np.ndarray  # (m,) [m s] PID integral q_I
    avoidance_state: np.ndarray  # (s,) Avoidance.get_state()
    obstacles: np.ndarray  # (K, 3) [m] the camera's held measurement
    x_ref: np.ndarray  # (m,) [m]
    xd_ref: np.ndarray  # (m,) [m/s] backward difference of x_ref


class Simulation:
    """The plant, the master, the camera and the recording around a :class:`Controller`.

    Assembled by :func:`wholearm.scenario.build`. The controller's rate sets the loop's.

    Raises:
        ParameterError: the controller's obstacle radii are not the obstacles'.
    """

    def __init__(
        self,
        controller: Controller,
        master: MasterDevice,
        path: PenPath,
        mapping: WorkspaceMap,
        obstacles: list[Obstacle] | None = None,
        camera: Camera | StereoCamera | None = None,
        duration: float = 60.0,
        plant_substeps: int = 4,
        settle_s: float = 2.0,
        q0: np.ndarray | None = None,
    ):
        self.controller = controller
        self.master = master
        self.path = path
        self.mapping = mapping
        self.obstacles = obstacles or []
        radii = [o.radius for o in self.obstacles]
        if not np.array_equal(controller.radii, radii):
            raise ParameterError(f"the controller knows obstacles of radii "
                                 f"{controller.radii.tolist()} m, the scene has {radii}",
                                 parameter="obstacles")
        seg = segments(self.obstacles)
        if not ((seg is None and controller.segments is None) or (
                seg is not None and controller.segments is not None
                and np.array_equal(seg, controller.segments))):
            raise ParameterError("the controller's capsule half-axes (obstacle_segments) are "
                                 "not the scene's obstacles'", parameter="obstacles")
        self.camera = camera or Camera()
        self.duration = float(duration)
        self.rate_hz = controller.rate_hz
        self.dt = controller.dt
        self.plant = Plant(controller.robot, plant_substeps)
        self.settle_s = float(settle_s)
        n = controller.robot.n
        self.q0 = np.zeros(n) if q0 is None else np.asarray(q0, float)
        self.steps = int(round(self.duration * self.rate_hz)) + 1
        self.t = np.arange(self.steps) * self.dt
        X, _, _, _ = path.sample(self.t)
        self.qm = master.joint_samples(X)  # (N, 3) what the master's encoders report

    @property
    def robot(self) -> Robot:
        """The slave's model (the controller's)."""
        return self.controller.robot

    @property
    def avoidance(self) -> Avoidance:
        """The controller's avoidance part."""
        return self.controller.avoidance

    def reference(self):
        """Master positions (3) at the control instants and their mapped reference."""
        Xm = np.array([self.master.dk(qm) for qm in self.qm])
        return Xm, self.mapping(Xm)

    def run(self, on_step: Callable[[int, StepSnapshot], None] | None = None) -> RunResult:
        """Run the loop; on an exception or Ctrl-C, keep what was computed so far.

        ``on_step(k, snapshot)``, if given, is called once per control step with the
        :class:`StepSnapshot` of instant k (copies, safe to keep), before that step's
        torque is computed; a progress bar is one such callback (the command line's).
        """
        ctl = self.controller
        robot, n, m, N, dt = self.robot, self.robot.n, self.robot.m, self.steps, self.dt
        K = len(self.obstacles)
        radii = ctl.radii
        rec = {
            "t": self.t.copy(),
            "q": np.zeros((N, n)),
            "v": np.zeros((N, n)),
            "tau": np.zeros((N, n)),
            "tau_o": np.zeros((N, n)),
            "tau_cmd": np.zeros((N, n)),
            "saturated": np.zeros((N, n), bool),
            "fallback": np.zeros(N, bool),
            "stale": np.zeros(N, bool),
            "q_int": np.zeros((N, m)),
            "q_master": self.qm.copy(),
            "x_master_raw": np.zeros((N, 3)),
            "x_master": np.zeros((N, m)),
            "x_slave": np.zeros((N, m)),
            "obstacle_true": np.zeros((N, K, 3)),
            "obstacle_measured": np.zeros((N, K, 3)),
            "obstacle_stamp": np.zeros((N, K)),
            "obstacle_radius": radii.copy(),
        }
        if ctl.segments is not None:  # capsules: each obstacle's half-axis (K, 3) [m]
            rec["obstacle_segment"] = ctl.segments.copy()
        sup = ctl.supervisor
        if sup is not None:
            rec["obstacle_estimate"] = np.zeros((N, K, 3))
            rec["obstacle_radius_seen"] = np.zeros((N, K))
        diag: dict[str, list] = {}
        true0 = np.array([o.position(0.0) for o in self.obstacles]).reshape(K, 3)
        stream = CameraStream(self.camera, true0, segments=ctl.segments)
        q, v = self.q0.copy(), np.zeros(n)
        done, error, trace = 0, None, None
        wall0 = time.perf_counter()
        try:
            ctl.reset()
            for k in range(N):
                t = self.t[k]
                Xm = self.master.dk(self.qm[k])  # (3)
                x_ref = self.mapping(Xm)
                true = np.array([o.position(t) for o in self.obstacles]).reshape(K, 3)
                meas = stream.step(t, true, radii)
                if on_step is not None:
                    ctl.advance()  # the states at instant k, for the snapshot
                    on_step(k, StepSnapshot(k, float(t), q.copy(), v.copy(), ctl.q_int,
                                            ctl.avoidance.get_state(), meas.copy(),
                                            x_ref.copy(), ctl.reference_rate(x_ref)))
                r = ctl.step(q, v, x_ref, meas, stamps=stream.stamps)
                rec["q"][k], rec["v"][k] = q, v
                rec["tau"][k], rec["tau_o"][k], rec["tau_cmd"][k] = r.tau, r.tau_o, r.tau_cmd
                rec["saturated"][k] = r.saturated
                rec["fallback"][k] = r.fallback
                rec["stale"][k] = r.stale
                if sup is not None:
                    rec["obstacle_estimate"][k], rec["obstacle_radius_seen"][k] = \
                        ctl.obstacles_seen()
                rec["q_int"][k] = r.q_int
                rec["x_master_raw"][k], rec["x_master"][k], rec["x_slave"][k] = Xm, x_ref, r.x
                rec["obstacle_true"][k], rec["obstacle_measured"][k] = true, meas
                rec["obstacle_stamp"][k] = stream.stamps
                for key, val in ctl.diagnostics().items():
                    diag.setdefault(key, []).append(val)
                done = k + 1
                if k == N - 1:
                    break
                q, v = self.plant.step(q, v, r.tau, dt)
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                    raise SimulationError(f"state became non-finite at t = {t + dt:.3f} s")
        except Terminated:
            error = "terminated"
        except KeyboardInterrupt:
            error = "interrupted"
        except Exception as exc:  # any failure after the start: keep the samples so far
            error = failure_reason(exc)
            if not isinstance(exc, WholearmError):  # not foreseen: keep where it came from
                trace = traceback.format_exc()
        wall = time.perf_counter() - wall0
        arrays = {k: (a[:done] if isinstance(a, np.ndarray) and a.shape[:1] == (N,) else a)
                  for k, a in rec.items()}
        diagnostics = {k: np.asarray(v) for k, v in diag.items()}
        sim_time = float(arrays["t"][-1]) if done else 0.0
        stopped = None
        while True:  # a Ctrl-C while the metrics are computed must not lose the run
            try:
                metrics = compute_metrics(robot, arrays, radii, self.settle_s, sim_time, wall)
                break
            except KeyboardInterrupt as exc:  # Terminated too: the samples are kept
                stopped = stopped or ("terminated" if isinstance(exc, Terminated)
                                      else "interrupted")
        metrics.update(fallback_metrics(arrays, ctl.fallbacks))
        metrics.update(stale_metrics(arrays, sup.events if sup is not None else [],
                                     ctl.rejected_measurements))
        metrics["camera_blobs"] = dict(stream.counts)  # gated association's counts
        metrics["completed"] = error is None
        metrics["partial"] = error is not None  # stopped early: the samples up to then
        if error:
            metrics["error"] = error
        if error is None and stopped is not None:
            metrics["stopped_after_run"] = stopped
        return RunResult(arrays, metrics, error is None, error, diagnostics, trace,
                         stopped if error is None else None)
