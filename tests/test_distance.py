"""The whole-arm distance query (wholearm.distance): gradients against finite differences,
links with several collision objects, and one clearance for the metrics and the objective."""

from __future__ import annotations

import dataclasses

import coal
import numpy as np
import pinocchio as pin
import pytest

from wholearm.bench import PANDA_Q0
from wholearm.distance import Clearances, WholeArmDistance
from wholearm.exceptions import ParameterError
from wholearm.metrics import clearances
from wholearm.objective import (
    ClearanceTerm,
    LinkEndTerm,
    ObjectiveContext,
    SquaredClearanceTerm,
    obstacle_term,
)
from wholearm.robot import load_robot

#: central differences with h = 1e-6 [rad]: truncation ~h^2, round-off ~1e-16 / h
H = 1e-6
FD_TOL = 1e-7  # [m/rad], against gradients of order 0.1 to 1 m/rad


def fd_gradient(query: WholeArmDistance, q, obs, radii) -> np.ndarray:
    """dc/dq ``(K, L, n)`` by central differences of the clearance."""
    n = len(q)
    out = np.zeros((len(radii), query.L, n))
    for j in range(n):
        d = np.zeros(n)
        d[j] = H
        cp = query.query(obs, radii, q=q + d, gradient=False).clearance
        cm = query.query(obs, radii, q=q - d, gradient=False).clearance
        out[:, :, j] = (cp - cm) / (2 * H)
    return out


def near_links(robot, q, rng, K: int) -> np.ndarray:
    """K obstacle centres scattered about the arm's joint origins at q."""
    robot.kinematics(q, np.zeros(robot.n))
    pts = np.array([robot.data.oMi[j].translation for j in robot.link_joint])
    obs = pts[rng.integers(len(pts), size=K)] + rng.normal(0.0, 0.1, (K, 3))
    if robot.task_axes == (0, 1):
        obs[:, 2] = 0.0
    return obs


def check_geometry(res: Clearances, obs, radii) -> None:
    """Witness points, normal and clearance describe one consistent configuration."""
    assert np.allclose(np.linalg.norm(res.normal, axis=2), 1.0, atol=1e-12)
    # the obstacle's witness lies on its sphere, the clearance along the normal from the link
    assert np.allclose(np.linalg.norm(res.witness_obstacle - obs[:, None, :], axis=2),
                       radii[:, None], atol=1e-12)
    assert np.allclose(res.witness_link + res.clearance[..., None] * res.normal,
                       res.witness_obstacle, atol=1e-12)


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
def test_gradient_matches_finite_differences(spec, rng):
    robot = load_robot(spec, armature=1e-3)
    query = WholeArmDistance(robot)
    radii = np.array([0.03, 0.05])
    inside = 0
    for _ in range(8):
        q = rng.uniform(np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5))
        obs = near_links(robot, q, rng, 2)
        res = query.query(obs, radii, q=q)
        assert res.gradient.shape == (2, len(robot.link_ids), robot.n)
        fd = fd_gradient(query, q, obs, radii)
        assert np.abs(fd - res.gradient).max() <= FD_TOL
        assert np.abs(res.gradient).max() > 0.1  # not a trivial comparison
        check_geometry(res, obs, radii)
        inside += int((res.clearance < 0).any())
        # the robot's own data, as in the control step, gives the same numbers
        robot.kinematics(q, np.zeros(robot.n))
        again = query.query(obs, radii)
        assert np.array_equal(again.clearance, res.clearance)
        assert np.allclose(again.gradient, res.gradient, rtol=0, atol=1e-14)
    assert inside > 0 if spec == "erd:panda" else True  # penetrating states too


def test_the_panda_query_ignores_the_models_self_collision_pairs(panda, rng):
    """The Panda comes with self-collision pairs (its SRDF); the query holds only
    link-obstacle pairs and each clearance is the link objects' own, by coal directly."""
    assert len(panda.collision_model.collisionPairs) > 0
    query = WholeArmDistance(panda)
    q = rng.uniform(panda.lower, panda.upper)
    obs = near_links(panda, q, rng, 1)
    radii = np.array([0.04])
    res = query.query(obs, radii, q=q)
    gm, gd, _ = query.geometry(radii)
    geoms = panda.link_geometry_ids()
    assert len(gm.collisionPairs) == len({g for ids in geoms for g in ids})
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    sphere = coal.Sphere(0.04)
    tf = coal.Transform3s(np.eye(3), obs[0])
    for i, ids in enumerate(geoms):
        ref = []
        for g in ids:
            M = gd.oMg[g]
            ref.append(coal.distance(panda.collision_model.geometryObjects[g].geometry,
                                     coal.Transform3s(M.rotation, M.translation), sphere, tf,
                                     req, coal.DistanceResult()))
        assert res.clearance[0, i] == pytest.approx(min(ref), abs=1e-12)
        assert res.geometry[0, i] == ids[int(np.argmin(ref))]


def _joint(name: str, parent: str, child: str, x: float, kind: str = "revolute") -> str:
    limit = ('<axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="5" velocity="5"/>'
             if kind == "revolute" else "")
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{x} 0 0"/>{limit}</joint>')


def _link(name: str, com: float, collisions: list[tuple[float, str]]) -> str:
    inertial = (f'<inertial><origin xyz="{com} 0 0"/><mass value="1"/><inertia ixx="0.01" '
                'iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>')
    geoms = "".join(f'<collision><origin xyz="{x} 0 0"/><geometry>{g}</geometry></collision>'
                    for x, g in collisions)
    return f'<link name="{name}">{inertial}{geoms}</link>'


def two_objects_urdf(link2_geometry: bool = True) -> str:
    """A planar 2R arm whose first link carries a box near its base and a ball at its end."""
    box1 = (0.1, '<box size="0.2 0.03 0.03"/>')
    ball = (0.32, '<sphere radius="0.04"/>')
    box2 = (0.15, '<box size="0.3 0.03 0.03"/>')
    return "".join([
        '<?xml version="1.0"?><robot name="two_objects"><link name="base"/>',
        _joint("j1", "base", "l1", 0.0), _link("l1", 0.2, [box1, ball]),
        _joint("l1_end", "l1", "l1e", 0.4, "fixed"), '<link name="l1e"/>',
        _joint("j2", "l1", "l2", 0.4), _link("l2", 0.15, [box2] if link2_geometry else []),
        _joint("tip_joint", "l2", "tip", 0.3, "fixed"), '<link name="tip"/></robot>',
    ])


@pytest.fixture(scope="module")
def two_objects(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "two_objects.urdf"
    path.write_text(two_objects_urdf())
    return load_robot(str(path), gravity=(0, 0, 0), tip_frame="tip",
                      link_frames=("l1_end", "tip"), task_axes=(0, 1))


def single_object_clearance(robot, gid: int, q, centre, radius) -> float:
    """Clearance from one collision object to the sphere, by coal directly."""
    import pinocchio as pin

    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata)
    M = gdata.oMg[gid]
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    return coal.distance(robot.collision_model.geometryObjects[gid].geometry,
                         coal.Transform3s(M.rotation, M.translation), coal.Sphere(radius),
                         coal.Transform3s(np.eye(3), np.asarray(centre, float)), req,
                         coal.DistanceResult())


def test_a_link_with_two_collision_objects(two_objects):
    """Link 1 carries a box and a ball: its clearance is the smaller of the two, its
    gradient the nearer object's, and the query says which one that is."""
    robot = two_objects
    box, ball = robot.link_geometry_ids()[0]
    query = WholeArmDistance(robot)
    radius = 0.02
    radii = np.array([radius])
    q = np.array([0.3, -0.4])
    seen = set()
    # An obstacle beside link 1, from its base (near the box) out to its end (the ball).
    for s in np.linspace(0.05, 0.38, 12):
        c, si = np.cos(q[0]), np.sin(q[0])
        centre = np.array([[s * c - 0.08 * si, s * si + 0.08 * c, 0.0]])
        res = query.query(centre, radii, q=q)
        d_box = single_object_clearance(robot, box, q, centre[0], radius)
        d_ball = single_object_clearance(robot, ball, q, centre[0], radius)
        assert res.clearance[0, 0] == pytest.approx(min(d_box, d_ball), abs=1e-12)
        active = box if d_box < d_ball else ball
        assert res.geometry[0, 0] == active
        seen.add(active)
        if abs(d_box - d_ball) < 1e-4:
            continue  # at the switch the clearance has a kink
        # the gradient is the active object's own: differences of its distance alone
        fd = np.zeros(robot.n)
        for j in range(robot.n):
            d = np.zeros(robot.n)
            d[j] = H
            fd[j] = (single_object_clearance(robot, active, q + d, centre[0], radius)
                     - single_object_clearance(robot, active, q - d, centre[0], radius)) / (2 * H)
        assert np.abs(res.gradient[0, 0] - fd).max() <= FD_TOL
        assert np.abs(fd).max() > 0.01
        check_geometry(res, centre, radii)
    assert seen == {box, ball}  # both objects were the nearest somewhere


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
def test_the_metrics_clearance_is_the_obstacle_terms(spec, rng):
    """The run's metrics (at given q) and the objective's whole-arm term (in the control
    step's kinematics) report the same clearances on the same random states."""
    robot = load_robot(spec, armature=1e-3)
    term = ClearanceTerm(robot, 0.05, 0.08)
    radii = np.array([0.02, 0.04])
    N = 12
    qs = rng.uniform(np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5),
                     (N, robot.n))
    obs = np.array([near_links(robot, q, rng, 2) for q in qs])
    metric = clearances(robot, qs, obs, radii)
    assert metric.shape == (N, 2, len(robot.link_ids))
    for k in range(N):
        kin = robot.kinematics(qs[k].copy(), np.zeros(robot.n))
        _, _, clear = term.distances(ObjectiveContext(robot, kin, kin.x, obs[k], radii))
        assert np.allclose(metric[k], clear, rtol=0, atol=1e-9)
        assert term.last_clearance == pytest.approx(metric[k].min(), abs=1e-9)
    assert np.nanmin(metric) < 0.05  # near the arm, not a trivial comparison


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda", "two_objects"])
def test_clearances_along_a_run_are_the_querys(spec, rng, two_objects):
    """WholeArmDistance.clearances (the metrics' pass over a run) gives query's clearances
    bit for bit, with spheres, capsules, no obstacle, and links with two objects; bad
    input is refused."""
    robot = two_objects if spec == "two_objects" else load_robot(spec)
    a, b = WholeArmDistance(robot), WholeArmDistance(robot)
    N = 15
    qs = rng.uniform(np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5),
                     (N, robot.n))
    for K, seg in ((0, None), (1, None), (3, None), (2, rng.uniform(-0.05, 0.05, (2, 3)))):
        obs = rng.uniform(-0.4, 0.4, (N, K, 3))
        radii = rng.uniform(0.01, 0.05, K)
        want = np.array([a.query(obs[k], radii, q=qs[k], gradient=False,
                                 segments=seg).clearance for k in range(N)])
        got = b.clearances(obs, radii, qs, seg)
        assert got.shape == (N, K, a.L) and np.array_equal(got, want.reshape(got.shape))
    with pytest.raises(ParameterError, match="obstacles must be finite"):
        b.clearances(np.zeros((N, 2, 3)), np.array([0.02]), qs)
    bad = qs.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ParameterError, match="q must be finite"):
        b.clearances(np.zeros((N, 1, 3)), np.array([0.02]), bad)


def test_the_result_is_frozen(planar):
    res = WholeArmDistance(planar).query(np.array([[0.05, -0.24, 0.0]]), [0.02],
                                         q=np.zeros(3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.clearance = np.zeros((1, 3))  # type: ignore[misc]
    for name in ("clearance", "witness_link", "witness_obstacle", "normal", "gradient",
                 "geometry"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(res, name)[...] = 0
    assert res.min == pytest.approx(0.05 - 0.0125 - 0.02, abs=1e-9)  # beside link 2
    empty = WholeArmDistance(planar).query(np.zeros((0, 3)), [], q=np.zeros(3))
    assert empty.clearance.shape == (0, 3) and np.isnan(empty.min)


def test_bad_input_is_refused(planar, tmp_path):
    query = WholeArmDistance(planar)
    with pytest.raises(ParameterError, match="obstacles must be 2 finite points"):
        query.query(np.zeros((1, 3)), [0.02, 0.03], q=np.zeros(3))
    with pytest.raises(ParameterError, match="finite points"):
        query.query(np.array([[np.nan, 0.0, 0.0]]), [0.02], q=np.zeros(3))
    with pytest.raises(ParameterError, match="q must be 3 finite values"):
        query.query(np.zeros((1, 3)), [0.02], q=np.zeros(2))
    with pytest.raises(ParameterError, match="radii must be finite and non-negative"):
        query.query(np.zeros((1, 3)), [-0.02], q=np.zeros(3))
    bare = tmp_path / "bare.urdf"
    bare.write_text(two_objects_urdf(link2_geometry=False))
    robot = load_robot(str(bare), tip_frame="tip", link_frames=("l1_end", "tip"))
    with pytest.raises(ParameterError, match="no collision geometry on joint 'j2'"):
        WholeArmDistance(robot)
    with pytest.raises(ParameterError, match="use distance = 'link-ends'"):
        ClearanceTerm(robot, 0.05, 0.08)


def test_each_obstacle_term_states_its_unit(planar):
    """alpha and rho are in the unit of e_o, which each obstacle term names."""
    assert isinstance(obstacle_term(planar, 0.002, 0.001), LinkEndTerm)
    assert isinstance(obstacle_term(planar, 0.05, 0.08, "whole-arm"), ClearanceTerm)
    squared = obstacle_term(planar, 0.002, 0.001, "whole-arm", "squared")
    assert isinstance(squared, SquaredClearanceTerm)
    assert (LinkEndTerm.unit, ClearanceTerm.unit, SquaredClearanceTerm.unit) == \
        ("m^2", "m", "m^2")
    with pytest.raises(ParameterError, match="unknown distance 'mesh'"):
        obstacle_term(planar, 0.05, 0.08, "mesh")
    with pytest.raises(ParameterError, match="unknown whole_arm_form 'cubic'"):
        obstacle_term(planar, 0.05, 0.08, "whole-arm", "cubic")
    # The same obstacle: e is the clearance [m] for one, its square [m^2] for the other.
    kin = planar.kinematics(np.zeros(3), np.zeros(3))
    ctx = ObjectiveContext(planar, kin, kin.x, np.array([[0.05, -0.24, 0.0]]),
                           np.array([0.02]))
    e_lin, _, clear = obstacle_term(planar, 0.05, 0.08, "whole-arm").distances(ctx)
    e_sq, _, _ = squared.distances(ctx)
    assert np.allclose(e_lin, clear) and np.allclose(e_sq, np.maximum(clear, 0) ** 2)


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
def test_min_clearance_is_the_querys_smallest_clearance(spec, rng):
    """The branch-and-bound smallest clearance equals min(bound, min(c + offset)) of the full
    query, bit for bit with spheres and to GJK's tolerance with capsules, with offsets and
    bounds; it computes fewer pairs than there are."""
    robot = load_robot(spec)
    full, bb = WholeArmDistance(robot), WholeArmDistance(robot)
    computed = []
    orig = pin.computeDistance

    def counting(*a):
        computed[-1] += 1
        return orig(*a)

    fixed_seg = rng.normal(0.0, 0.04, (4, 3))
    if robot.task_axes == (0, 1):
        fixed_seg[:, 2] = 0.0
    for i in range(60):
        K = 4
        q = rng.uniform(robot.lower, robot.upper) if spec == "planar3r" else \
            np.array(PANDA_Q0) + rng.normal(0, 0.3, 7)
        obs = near_links(robot, q, rng, K)
        radii = rng.uniform(0.01, 0.05, K)
        seg = fixed_seg if i % 3 == 0 else None  # one capsule set: its geometry persists
        off = rng.uniform(0.0, 0.03, K) if i % 2 else None
        bound = (np.inf, 0.3, 0.05)[i % 3]
        c = full.query(obs, radii, q=q, gradient=False, segments=seg).clearance
        want = min(bound, float((c.min(axis=1) + (0.0 if off is None else off)).min()))
        computed.append(0)
        pin.computeDistance = counting
        try:
            got = bb.min_clearance(obs, radii, q, offset=off, bound=bound, segments=seg)
        finally:
            pin.computeDistance = orig
        if seg is None:
            assert got == want
        else:  # GJK (capsule against mesh) starts from its last guess: to its tolerance
            assert got == pytest.approx(want, abs=1e-6)
    assert np.mean(computed) < 0.5 * len(full.pair_geom)
    with pytest.raises(ParameterError, match="offset must be 4 finite values"):
        bb.min_clearance(obs, radii, q, offset=np.zeros(3))
    with pytest.raises(ParameterError, match="finite points"):
        bb.min_clearance(obs * np.nan, radii, q)
    assert bb.min_clearance(np.zeros((0, 3)), np.zeros(0), q, bound=0.2) == 0.2


@pytest.mark.parametrize("capsules", [False, True])
def test_radii_changed_in_place_reach_the_query(panda, rng, capsules):
    """A caller that inflates its radii array in place (as the supervisor's estimate does)
    gets the clearances of the new radii, from the full query, the far field and
    min_clearance alike: the same as a fresh query's."""
    q = np.array(PANDA_Q0)
    obs = near_links(panda, q, rng, 3) + 0.1
    seg = rng.normal(0.0, 0.04, (3, 3)) if capsules else None
    radii = np.array([0.02, 0.03, 0.04])
    queries = [WholeArmDistance(panda), WholeArmDistance(panda, far_field=0.05)]
    for d in queries:
        d.query(obs, radii, q=q, segments=seg)
    bb = WholeArmDistance(panda)
    bb.min_clearance(obs, radii, q, segments=seg)
    radii += 0.015  # in place
    fresh = WholeArmDistance(panda).query(obs, radii.copy(), q=q, segments=seg)
    # a capsule against a mesh goes through GJK, which starts from its last guess: equal to
    # its tolerance, not bit for bit
    tol = 1e-6 if capsules else 1e-12
    for d in queries:
        got = d.query(obs, radii, q=q, segments=seg)
        np.testing.assert_allclose(got.clearance, fresh.clearance, rtol=0, atol=tol)
    assert bb.min_clearance(obs, radii, q, segments=seg) == pytest.approx(fresh.min, abs=tol)
