"""The plant (1) and its integration between control instants."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wholearm.plant import Plant
from wholearm.robot import load_robot
from wholearm.scenario import build, resolve


def test_friction_enters_as_viscous_torque(planar, rng):
    plant = Plant(planar)
    q, v, tau = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    a = plant.acceleration(q, v, tau)
    M = pin.crba(planar.model, planar.model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    nle = pin.nonLinearEffects(planar.model, planar.model.createData(), q, v)
    assert np.allclose(M @ a + nle + 0.1 * v, tau, atol=1e-10)


def test_energy_is_conserved_without_friction_and_torque():
    r = load_robot("planar3r", armature=1e-3)
    r.model.damping[:] = 0.0
    plant = Plant(r, substeps=4)
    plant.friction = np.zeros(3)
    d = r.model.createData()
    q, v = np.array([0.5, -0.3, 0.8]), np.zeros(3)

    def energy(q, v):
        pin.computeAllTerms(r.model, d, q, v)
        return pin.computeKineticEnergy(r.model, d, q, v) + \
            pin.computePotentialEnergy(r.model, d, q)

    e0 = energy(q, v)
    for _ in range(1000):  # 2 s of free swinging
        q, v = plant.step(q, v, np.zeros(3), 0.002)
    assert abs(energy(q, v) - e0) < 1e-6 * max(1.0, abs(e0))


def test_plant_step_is_converged():
    """Halving the plant step changes the closed-loop trajectory by < 1 um at the tip.

    The stated tolerance: 1e-6 m on the tip and 1e-5 rad on the joints over the first
    10 s of the paper run (saturated start and writing included).
    """
    traj = {}
    for sub in (4, 8):
        raw = {"duration": 10.0, "simulation": {"plant_substeps": sub}}
        res = build(resolve(raw)).run()
        traj[sub] = res.arrays
    dx = np.max(np.abs(traj[4]["x_slave"] - traj[8]["x_slave"]))
    dq = np.max(np.abs(traj[4]["q"] - traj[8]["q"]))
    assert dx < 1e-6, dx
    assert dq < 1e-5, dq


def test_a_bad_step_is_refused_not_integrated(planar):
    """dt = NaN returned NaN states silently, dt < 0 integrated backwards, and a short q
    raised Pinocchio's C++ error."""
    import pytest

    from wholearm.exceptions import ParameterError

    plant = Plant(planar)
    z = np.zeros(3)
    for dt in (float("nan"), -0.002, 0.0, float("inf"), True, "0.002"):
        with pytest.raises(ParameterError, match="dt"):
            plant.step(z, z, z, dt)
    with pytest.raises(ParameterError, match="q must have shape"):
        plant.step(z[:2], z, z, 0.002)
    q, v = plant.step(z, z, z, np.float64(0.002))  # a numpy scalar is a number of seconds
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
