"""Two options of the self-motion scan's choice.

* ``joint_floor`` (``scan_joint_floor``): a path the scan chooses keeps every joint at
  least ``min(current margin, joint_floor)`` from its limit. Without it a path may pass
  ``floor / rad_to_m`` (0.08 rad) from a limit; while the arm travels such a path the
  reference moves, the curve's fold deepens, and the joint leaves its range.
* ``urgency`` (``scan_urgency``): the stay bias (margin, travel cost) shrinks as the arm
  nears an obstacle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.planar import PlanarArm
from wholearm.self_motion import SelfMotionScan


def near_states(robot, count: int, seed: int):
    """Postures, many of them near a joint limit, with an obstacle near a link."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = rng.uniform(-2.5, 2.5, 3)
        pts = robot.link_points(q)
        o = np.array([pts[rng.integers(1, 4)] + np.r_[rng.normal(0, 0.05, 2), 0.0]])
        yield q, pts[-1][:2], o, rng.uniform(0.01, 0.03, 1)


def path_margins(sc: SelfMotionScan, q, x, o, r, direction: int, distance: float):
    """Joint margins [rad] of the grid postures the scan's path passes to go
    ``distance`` along ``direction`` from q (the walk of the scan, rebuilt)."""
    Q, reached, _ = sc.scores(x, o, r)
    dq = Q - q
    dq -= 2 * math.pi * np.rint(dq / (2 * math.pi))
    dist = np.where(reached, np.abs(dq).max(axis=-1), np.inf)
    b0, i0 = np.unravel_index(int(np.argmin(dist)), dist.shape)
    nodes = sc._walk(int(b0), int(i0), direction, reached)
    bb, ii = nodes.T
    steps = np.diff(Q[np.r_[b0, bb], np.r_[i0, ii]], axis=0)
    steps -= 2 * math.pi * np.rint(steps / (2 * math.pi))
    arc = np.cumsum(np.linalg.norm(steps, axis=1))
    P = Q[bb, ii][arc <= distance + 1e-12]
    return np.minimum(P - sc.lower, sc.upper - P).min(axis=-1)


def test_a_chosen_path_keeps_the_joint_floor(planar):
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    floored = SelfMotionScan(arm, q_limit=2.618, joint_floor=0.5)
    checked = changed = 0
    for q, x, o, r in near_states(planar, 300, seed=5):
        res = floored.scan(q, x, o, r)
        base = plain.scan(q, x, o, r)
        changed += (res.direction, res.distance) != (base.direction, base.distance)
        if res.direction == 0:
            continue
        now = float(np.minimum(q - floored.lower, floored.upper - q).min())
        m = path_margins(floored, q, x, o, r, res.direction, res.distance)
        # the path's grid postures keep the floor (the start's own node may sit a grid step
        # nearer the limit than q itself)
        assert m[1:].min() >= min(now, 0.5) - 1e-12
        checked += 1
    assert checked > 30
    # and without the floor some chosen paths pass nearer than 0.5 rad: the floor matters
    assert changed > 5


def test_paths_that_dip_below_the_floor_are_cut(planar):
    """Among the states where the plain scan's path passes within 0.2 rad of a limit, the
    floored scan's path never does (unless the arm is already that near)."""
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    floored = SelfMotionScan(arm, q_limit=2.618, joint_floor=0.5)
    dipping = 0
    for q, x, o, r in near_states(planar, 300, seed=6):
        base = plain.scan(q, x, o, r)
        now = float(np.minimum(q - plain.lower, plain.upper - q).min())
        if base.direction == 0 or now < 0.5:
            continue
        if path_margins(plain, q, x, o, r, base.direction, base.distance)[1:].min() > 0.2:
            continue
        dipping += 1
        res = floored.scan(q, x, o, r)
        if res.direction:
            assert path_margins(floored, q, x, o, r, res.direction,
                                res.distance)[1:].min() >= 0.5 - 1e-12
    assert dipping > 3


def test_the_floor_changes_nothing_far_from_the_limits(planar):
    """A floor below what the score's own floor keeps (0.08 rad) leaves the scan as it
    was, bit for bit, for an arm clear of the obstacles (in contact, the score's floor is
    the negative score of now, which no longer bounds the joint margin)."""
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    floored = SelfMotionScan(arm, q_limit=2.618, joint_floor=1e-9)
    compared = 0
    for q, x, o, r in near_states(planar, 100, seed=7):
        a, b = plain.scan(q, x, o, r), floored.scan(q, x, o, r)
        if a.current <= 0:
            continue
        compared += 1
        assert (a.direction, a.distance, a.score, a.options) == \
            (b.direction, b.distance, b.score, b.options)
    assert compared > 30


def test_a_floored_scan_in_parts_is_the_whole_scan(planar):
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, joint_floor=0.5)
    for q, x, o, r in near_states(planar, 30, seed=8):
        whole = sc.scan(q, x, o, r)
        job = sc.start(q, x, o, r, 8)
        while not job.step():
            pass
        assert (job.result.direction, job.result.distance, job.result.options) == \
            (whole.direction, whole.distance, whole.options)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf])
def test_a_bad_joint_floor_is_refused(planar, bad):
    with pytest.raises(ParameterError, match="joint_floor"):
        SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, joint_floor=bad)


# -- urgency: the stay bias shrinks near an obstacle ---------------------------------------
def test_urgency_scales_the_stay_bias_by_the_current_score(planar):
    """With urgency u the scan's margin and travel cost are scaled by
    ``max(1 - u, min(1, score / cap))``: a scan that goes somewhere without urgency goes
    somewhere with it (its best way gains no less and needs less), and near an obstacle
    some scans that stayed now go."""
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    urgent = SelfMotionScan(arm, q_limit=2.618, urgency=0.75)
    more = 0
    for q, x, o, r in near_states(planar, 300, seed=9):
        a, b = plain.scan(q, x, o, r), urgent.scan(q, x, o, r)
        assert a.bias == 1.0
        if b.options:  # the walk ran: the bias follows the current score
            assert b.bias == pytest.approx(max(0.25, min(1.0, b.current / urgent.cap)))
        if a.direction:
            assert b.direction
        more += b.direction != 0 and a.direction == 0
    assert more > 5


def test_a_bad_urgency_is_refused(planar):
    for bad in (-0.1, 1.5, math.nan):
        with pytest.raises(ParameterError, match="urgency"):
            SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, urgency=bad)


# -- foresight reach: a slow obstacle is predicted further ahead ---------------------------
def test_reach_predicts_each_obstacle_over_its_travel_time(planar):
    """With ``foresight_reach`` an obstacle is predicted over reach / speed (clipped to
    [foresight_s, foresight_max_s]) with the slack of the base horizon: the scores equal
    those of a base-horizon scan of an obstacle that many times faster."""
    arm = PlanarArm.from_robot(planar)
    base = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0)
    reach = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0, foresight_reach=0.12,
                           foresight_max_s=4.0)
    for q, x, o, r in near_states(planar, 20, seed=10):
        Q, _, V = base.scores(x, o, r)
        for speed, horizon in ((0.03, 4.0), (0.06, 2.0), (0.2, 1.0), (0.01, 4.0)):
            v = np.array([[speed, 0.0, 0.0]])
            got = reach.foresight_scores(Q, V, o, v, r)
            want = base.foresight_scores(Q, V, o, v * horizon, r)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_reach_off_is_the_plain_foresight_bit_for_bit(planar):
    arm = PlanarArm.from_robot(planar)
    base = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0)
    off = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0, foresight_reach=0.0)
    for q, x, o, r in near_states(planar, 30, seed=11):
        v = np.array([[0.02, -0.01, 0.0]])
        a, b = base.scan(q, x, o, r, v), off.scan(q, x, o, r, v)
        assert (a.direction, a.distance, a.score, a.options) == \
            (b.direction, b.distance, b.score, b.options)


def test_a_slow_obstacle_seen_further_ahead_changes_some_choices(planar):
    """An obstacle creeping at 3 cm/s toward the arm: within 1 s it moves 3 cm, within
    4 s 12 cm; the longer look changes the scan's choice in some states."""
    arm = PlanarArm.from_robot(planar)
    base = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0)
    reach = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0, foresight_reach=0.12)
    changed = 0
    for q, x, o, r in near_states(planar, 200, seed=12):
        pts = planar.link_points(q)
        toward = pts[2] - o[0]
        toward[2] = 0.0
        v = 0.03 * toward[None] / max(float(np.linalg.norm(toward)), 1e-9)
        a, b = base.scan(q, x, o, r, v), reach.scan(q, x, o, r, v)
        changed += (a.direction, a.distance) != (b.direction, b.distance)
    assert changed > 5


@pytest.mark.parametrize("reach,longest", [(-0.1, 4.0), (math.nan, 4.0), (0.1, 0.5),
                                           (0.1, math.inf)])
def test_a_bad_reach_is_refused(planar, reach, longest):
    with pytest.raises(ParameterError, match="foresight_reach"):
        SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, foresight_s=1.0,
                       foresight_reach=reach, foresight_max_s=longest)


# -- the timed scan: a posture counts from the instant the drive gets there ----------------
def test_the_timeline_starts_now_and_predicts_each_obstacle_up_to_its_horizon(planar):
    arm = PlanarArm.from_robot(planar)
    sc = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.0, foresight_reach=0.12,
                        foresight_samples=8, arrival_speed=1.5)
    for q, x, o, r in near_states(planar, 10, seed=13):
        Q, _, V = sc.scores(x, o, r)
        o2 = np.vstack([o, o + [[0.3, 0.0, 0.0]]])
        r2 = np.r_[r, r]
        V2 = sc.scores(x, o2, r2)[2]
        vel = np.array([[0.03, 0.0, 0.0], [0.24, 0.0, 0.0]])  # horizons 4 s and 1 s
        np.testing.assert_allclose(sc.horizons(vel), [4.0, 1.0])
        times = sc.times(vel)
        np.testing.assert_allclose(times, np.arange(9) * 0.5)
        tl = sc.timeline(Q, V2, o2, vel, r2)
        assert tl.shape == (2, sc.P, 9)
        np.testing.assert_array_equal(tl[..., 0], V2)
        jm = np.minimum(Q - sc.lower, sc.upper - Q).min(axis=-1) * sc.rad_to_m
        for j, tau in enumerate(times[1:], start=1):
            c0 = arm.clearance(Q, o2[:1] + tau * vel[:1], r2[:1]).min(axis=(-1, -2))
            want = c0 + sc.foresight_slack * 1.0 * tau / 4.0
            if tau <= 1.0:  # the fast obstacle counts up to its own horizon only
                c1 = arm.clearance(Q, o2[1:] + tau * vel[1:], r2[1:]).min(axis=(-1, -2))
                want = np.minimum(want, c1 + sc.foresight_slack * tau)
            np.testing.assert_allclose(tl[..., j], np.minimum(np.minimum(want, jm), sc.cap),
                                       atol=1e-12)


def test_a_timed_scan_in_parts_is_the_whole_scan(planar):
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, foresight_s=1.0,
                        foresight_reach=0.25, foresight_samples=8, arrival_speed=1.5)
    for q, x, o, r in near_states(planar, 30, seed=14):
        v = np.array([[0.05, -0.1, 0.0]])
        whole = sc.scan(q, x, o, r, v)
        job = sc.start(q, x, o, r, 8, v)
        while not job.step():
            pass
        assert (job.result.direction, job.result.distance, job.result.options) == \
            (whole.direction, whole.distance, whole.options)


def test_the_timed_scan_ignores_an_obstacle_gone_before_the_arm_arrives(planar):
    """An obstacle crossing the arm fast (0.6 m/s) lowers the plain foresight's score of
    every posture it sweeps within the horizon (the minimum over the horizon). In the
    timed scan a posture the drive reaches at the horizon's end is scored by the last
    instant alone, where the obstacle has gone on: never lower, and higher for many."""
    arm = PlanarArm.from_robot(planar)
    kw = dict(q_limit=2.618, foresight_s=1.0, foresight_samples=8)
    plain = SelfMotionScan(arm, **kw)
    timed = SelfMotionScan(arm, arrival_speed=1.5, **kw)
    higher = 0
    v = np.array([[0.6, 0.0, 0.0]])
    for q, x, o, r in near_states(planar, 100, seed=15):
        start = o - [[0.3, 0.0, 0.0]]  # 0.3 m before the link: it crosses it at 0.5 s
        Q, _, V = plain.scores(x, start, r)
        G = plain.foresight_scores(Q, V, start, v, r)
        T = timed.timeline(Q, V, start, v, r)
        assert np.all(T[..., -1] >= G - 1e-12)
        higher += int(np.count_nonzero(T[..., -1] > G + 1e-3) > 10)
    assert higher > 20


def test_a_fixed_reverse_margin_keeps_the_way_against_a_slightly_better_other():
    """``scan_reverse_margin``: near an obstacle the urgency shrinks the margin the other way
    must beat the current one by (here to a quarter of 10 mm); a fixed margin for turning
    back keeps the arm going unless the other way is better by that much."""
    from wholearm.self_motion import ScanResult

    def result(other: float) -> ScanResult:
        return ScanResult(-1, 1.0, other, 0.040, np.array([1.0, 0.0, 0.0]),
                          ((1, 0.050, 1.2), (-1, other, 1.0)), bias=0.25)

    assert result(0.055).choose(1, 0.01) == (-1, 1.0)  # 55 > 50 + 2.5 mm: it turns back
    assert result(0.055).choose(1, 0.01, 0.02) == (1, 1.2)  # 55 <= 50 + 20 mm: it goes on
    assert result(0.075).choose(1, 0.01, 0.02) == (-1, 1.0)  # better by 25 mm: it turns
    # staying is not a way: a way no better than the current posture is left as before
    stale = ScanResult(0, 0.0, 0.040, 0.060, np.array([1.0, 0.0, 0.0]),
                       ((1, 0.050, 1.2), (-1, 0.045, 1.0)), bias=0.25)
    assert stale.choose(1, 0.01, 0.02) == (0, 0.0)


def test_a_negative_reverse_margin_is_refused():
    from wholearm.avoidance.gradient_flow import GradientFlow

    with pytest.raises(ParameterError, match="scan_reverse_margin"):
        GradientFlow(3, scan_reverse_margin=-0.01)


def _limited(a: SelfMotionScan, b: SelfMotionScan, first, second):
    """The ranking scores of scan ``b`` (rise-limited) and ``a`` (plain) on the second
    of two scans, each scanner having seen ``first`` before."""
    out = []
    for sc in (a, b):
        captured = {}
        orig = sc._limit_rise

        def spy(G, reached, now_goal, orig=orig, captured=captured):
            G, now_goal = orig(G, reached, now_goal)
            captured["G"], captured["reached"], captured["now"] = G, reached, now_goal
            return G, now_goal

        sc._limit_rise = spy
        sc.scan(*first)
        res = sc.scan(*second)
        out.append((captured["G"], captured["reached"], captured["now"], res))
    return out


def test_rise_limit_caps_rises_and_lets_falls_through(planar):
    """``rise`` (``scan_rise_rate`` times the period): from one scan to the next a
    posture's ranking score rises by at most ``rise``, a fall counts at once, and the
    current posture's score is held the same way."""
    arm = PlanarArm.from_robot(planar)
    q = np.array([0.4, 1.0, -0.8])
    x = planar.link_points(q)[-1][:2]
    near = np.array([planar.link_points(q)[2] + np.r_[0.03, 0.02, 0.0]])
    far = near + np.r_[0.08, 0.05, 0.0]
    r = np.array([0.02])
    rise = 0.005
    plain, limited = SelfMotionScan(arm, q_limit=2.618), SelfMotionScan(arm, q_limit=2.618,
                                                                       rise=rise)
    # the obstacle leaves: scores rise, and the limited ones by at most 5 mm
    (G0, R0, now0, _), (G1, R1, now1, _) = _limited(plain, limited, (q, x, near, r),
                                                     (q, x, far, r))
    G_near = SelfMotionScan(arm, q_limit=2.618).scores(x, near, r)[2]
    both = R0 & R1
    assert np.all(G1[both] <= G_near[both] + rise + 1e-12)
    assert np.all(G1[both] <= G0[both] + 1e-12)
    assert np.count_nonzero(G0[both] > G_near[both] + rise + 1e-3) > 50  # it did rise
    assert now1 <= float(SelfMotionScan(arm, q_limit=2.618)._score(q[None], near, r)[0]) \
        + rise + 1e-12 < now0
    # the obstacle comes back: the fall is taken at once, the same as without the limit
    (G0, R0, now0, res0), (G1, R1, now1, res1) = _limited(
        SelfMotionScan(arm, q_limit=2.618), SelfMotionScan(arm, q_limit=2.618, rise=rise),
        (q, x, far, r), (q, x, near, r))
    assert np.array_equal(G0[R0 & R1], G1[R0 & R1]) and now0 == now1
    assert (res0.direction, res0.distance) == (res1.direction, res1.distance)
    # forget() starts afresh: the next scan is the plain one
    limited.forget()
    a, b = limited.scan(q, x, far, r), plain.scan(q, x, far, r)
    assert (a.direction, a.distance, a.score, a.current, a.options) == (
        b.direction, b.distance, b.score, b.current, b.options)


def test_rise_limited_scan_in_parts_is_the_whole_scan(planar):
    """The rise limit's memory is the same whether a scan is done whole or in parts."""
    arm = PlanarArm.from_robot(planar)
    whole = SelfMotionScan(arm, q_limit=2.618, rise=0.004, foresight_s=1.0)
    parts = SelfMotionScan(arm, q_limit=2.618, rise=0.004, foresight_s=1.0)
    q = np.array([0.4, 1.0, -0.8])
    x = planar.link_points(q)[-1][:2]
    o0 = planar.link_points(q)[2] + np.r_[0.10, 0.04, 0.0]
    v = np.array([[-0.2, -0.05, 0.0]])
    r = np.array([0.02])
    for k in range(6):
        o = np.array([o0 + 0.1 * k * v[0]]) + np.r_[0.01 * (-1) ** k, 0.0, 0.0]
        a = whole.scan(q, x, o, r, v)
        b = parts.start(q, x, o, r, 8, v).finish()
        assert (a.direction, a.distance, a.score, a.current, a.options) == (
            b.direction, b.distance, b.score, b.current, b.options)


def test_a_negative_rise_rate_is_refused():
    from wholearm.avoidance.gradient_flow import GradientFlow

    with pytest.raises(ParameterError, match="scan_rise_rate"):
        GradientFlow(3, scan_rise_rate=-0.01)
    with pytest.raises(ParameterError, match="rise"):
        SelfMotionScan(PlanarArm.from_robot(__import__("wholearm").load_robot("planar3r")),
                       rise=float("nan"))


@pytest.mark.parametrize(("term", "kwargs", "parameter"), [
    ("planar", {"weight": -1.0}, "weight"),
    ("planar", {"period": 0.0}, "period"),
    ("planar", {"d0": math.nan}, "d0"),
    ("planar", {"drive_speed": -1.5}, "drive_speed"),
    ("planar", {"drive_lead": "abc"}, "drive_lead"),
    ("planar", {"reverse_margin": -0.01}, "reverse_margin"),
    ("planar", {"rise_rate": math.inf}, "rise_rate"),
    ("planar", {"joint_reserve": -0.1}, "joint_reserve"),
    ("planar", {"joint_reserve": 2.618}, "joint_reserve"),  # half of each joint's range
    ("spatial", {"period": -0.1}, "period"),  # was unkeyed
    ("spatial", {"drive_speed": 0.0}, "drive_speed"),
    ("spatial", {"drive_lead": math.nan}, "drive_lead"),
])
def test_the_self_motion_terms_key_each_refused_number(term, kwargs, parameter, request):
    """Both self-motion terms check their numbers with one rule and name the argument."""
    from wholearm.objective import SelfMotionTerm, SpatialSelfMotionTerm

    robot = request.getfixturevalue("planar" if term == "planar" else "panda")
    cls = SelfMotionTerm if term == "planar" else SpatialSelfMotionTerm
    if term == "planar":
        kwargs = {"weight": 0.5, **kwargs}
    with pytest.raises(ParameterError) as err:
        cls(robot, **kwargs)
    assert err.value.parameter == parameter
    assert parameter in str(err.value)


def test_the_joint_reserve_brings_the_scans_limits_nearer(planar):
    """``scan_joint_reserve`` r: every posture's joint-margin score is r rad (times
    rad_to_m) lower wherever the clearance cap does not bind, and the drive stops short of a
    joint that is within r of its limit."""
    from wholearm.avoidance.gradient_flow import GradientFlow
    from wholearm.objective import SelfMotionTerm

    r = 0.2
    a = SelfMotionTerm(planar, weight=0.5)
    b = SelfMotionTerm(planar, weight=0.5, joint_reserve=r)
    np.testing.assert_allclose(b.scanner.lower, a.scanner.lower + r)
    np.testing.assert_allclose(b.scanner.upper, a.scanner.upper - r)
    x = planar.link_points(np.array([0.3, 0.8, 1.9]))[-1][:2]
    none = (np.zeros((0, 3)), np.zeros(0))
    _, reached, sa = a.scanner.scores(x, *none)
    _, _, sb = b.scanner.scores(x, *none)
    free = reached & (sa < a.scanner.cap - 1e-9)
    assert free.sum() > 100
    np.testing.assert_allclose((sa - sb)[free], r * a.scanner.rad_to_m, atol=1e-12)
    q = np.array([0.2, 0.5, a.scanner.upper[2] - 0.15])
    for term in (a, b):  # the drive moves q3 toward its limit, 0.15 rad from it
        term.sign, term.dist, term.drive_speed, term.drive_lead = 1.0, 1.0, 1.0, 0.1
        term.q_scan = q.copy()
    kin = planar.kinematics(q, np.zeros(3))
    n = a._null(kin.J)
    if n[2] < 0:
        for term in (a, b):
            term.sign = -1.0
    assert np.linalg.norm(a.velocity_reference(kin)) > 0.1
    np.testing.assert_array_equal(b.velocity_reference(kin), 0.0)
    with pytest.raises(ParameterError) as err:
        GradientFlow(3, scan_joint_reserve=-0.05)
    assert err.value.parameter == "scan_joint_reserve"


def test_the_scan_cap_is_where_every_posture_is_equally_good(planar):
    """``scan_cap`` c: the scores of the postures are min(score, c). An obstacle 0.17 m from
    the arm leaves the default's 0.12 m cap reached, so the scan stays; with c = 0.2 m the
    same scan ranks the postures and moves toward one that scores 0.2 m. The option reaches
    the scan through the flow, and a bad value is refused at its key."""
    from wholearm.avoidance.gradient_flow import GradientFlow
    from wholearm.objective import SelfMotionTerm
    from wholearm.runtime import ControllerConfig

    a = SelfMotionTerm(planar, weight=0.5)
    b = SelfMotionTerm(planar, weight=0.5, cap=0.2)
    assert a.scanner.cap == 0.12 and b.scanner.cap == 0.2
    q0 = np.array([0.3, 0.8, 0.7])
    x = planar.link_points(q0)[-1][:2]
    obst, radii = np.array([[-0.1, -0.3, 0.0]]), np.array([0.02])
    _, reached, sa = a.scanner.scores(x, obst, radii)
    _, _, sb = b.scanner.scores(x, obst, radii)
    np.testing.assert_allclose(sa[reached], np.minimum(sb[reached], 0.12), atol=1e-15)
    assert sb[reached].max() == pytest.approx(0.2)
    assert (sb[reached] > 0.12 + 1e-6).sum() > 50  # ranked by b, equal for a
    ra, rb = a.scanner.scan(q0, x, obst, radii), b.scanner.scan(q0, x, obst, radii)
    assert ra.current == pytest.approx(0.12) and (ra.direction, ra.distance) == (0, 0.0)
    assert 0.15 < rb.current < 0.19  # the clearance now, under the larger cap
    assert rb.direction != 0 and rb.distance > 0.1 and rb.score == pytest.approx(0.2)
    ctl = ControllerConfig().slave_controller(planar)
    for value in (None, 0.2):
        f = GradientFlow(planar.n, **({} if value is None else {"scan_cap": value}))
        f.reset(planar, ctl, 0.002)
        (term,) = [t for t in f.extra if isinstance(t, SelfMotionTerm)]
        assert term.scanner.cap == (0.12 if value is None else value)
    with pytest.raises(ParameterError) as err:
        GradientFlow(3, self_motion=0.5, flow="levenberg-marquardt", scan_cap=0.0)
    assert err.value.parameter == "scan_cap"


def test_the_pull_counts_progress_with_its_sign_as_the_drive_does(planar):
    """The pull's distance still to go is d - s n(q).(q - q_scan), as the drive's: a
    posture moved back along the self-motion is farther from the target, not nearer."""
    from types import SimpleNamespace

    from wholearm.objective import SelfMotionTerm

    term = SelfMotionTerm(planar, weight=0.5)
    q0 = np.array([0.3, 0.8, 1.9])
    kin0 = planar.kinematics(q0, np.zeros(3))
    n = term._null(kin0.J)
    term.sign, term.dist, term.q_scan = 1.0, 1.0, q0.copy()
    term.drive_speed, term.drive_lead = 10.0, 1.0  # the drive's speed is then d left
    term.scanner.lower, term.scanner.upper = np.full(3, -10.0), np.full(3, 10.0)  # no slowing
    for step in (-0.05, 0.05, 0.9):
        q = q0 + step * n  # along the null vector at q0, to first order on the curve
        kin = planar.kinematics(q, np.zeros(3))
        nq = term._null(kin.J)
        along = float(nq @ (q - q0))
        ctx = SimpleNamespace(n=3, kin=kin)
        value, g, _ = term.value_grad_hess_q(ctx)
        expect = max(1.0 - along, 0.0)
        assert (along < 0) == (step < 0) and abs(along - step) < 0.02
        np.testing.assert_allclose(value, term.w * expect, rtol=1e-12)
        np.testing.assert_allclose(g, -term.w * min(1.0, expect / term.d0) * nq,
                                   rtol=1e-12, atol=1e-15)
        # the drive asks for the same distance left (its speed is d / lead here)
        np.testing.assert_allclose(np.linalg.norm(term.velocity_reference(kin)),
                                   min(term.drive_speed, expect / term.drive_lead),
                                   rtol=1e-9)


def test_the_evidence_rule_takes_a_way_that_stays_a_little_better(planar):
    """scan_evidence h: a way whose advantage over staying (score - per_rad bias d -
    current) is small but lasting is taken once its sum over the scans reaches h; one
    that swings about zero is not; with h = 0 the scan's own choice stands."""
    from wholearm.objective import SelfMotionTerm
    from wholearm.self_motion import ScanResult

    def result(current, way):  # the -1 way 2 rad long; +1 a step, no better than now;
        # the scan's one-shot rule stays (direction 0)
        return ScanResult(0, 0.0, current, current, np.array([1.0, 0.0, 0.0]),
                          ((1, current, 0.03), (-1, way, 2.0)), 1.0)

    n = np.array([1.0, 0.0, 0.0])  # aligned with the scan's +1 tangent
    q = np.zeros(3)
    term = SelfMotionTerm(planar, weight=0.5, evidence=0.005)
    per_rad = term.scanner.per_rad
    adv = 0.004  # 4 mm better than staying after the travel cost: 0.4 mm s a scan
    taken = []
    for _ in range(20):
        term._decide(result(0.08, 0.08 + adv + per_rad * 2.0), q, n)
        taken.append(term.sign)
    k = taken.index(-1.0)  # the sum reaches 5 mm s at the 13th scan
    assert k == int(np.ceil(0.005 / (term.period * adv))) - 1
    assert all(s == 0.0 for s in taken[:k]) and term.dist == 2.0
    # an advantage that swings about zero (+-20 mm) sums to nothing lasting
    swing = SelfMotionTerm(planar, weight=0.5, evidence=0.005)
    for i in range(40):
        swing._decide(result(0.08, 0.08 + per_rad * 2.0 + (0.02 if i % 2 else -0.02)),
                      q, n)
        assert swing.sign == 0.0
    off = SelfMotionTerm(planar, weight=0.5)  # h = 0: the one-shot rule alone
    for _ in range(40):
        off._decide(result(0.08, 0.08 + adv + per_rad * 2.0), q, n)
        assert off.sign == 0.0


def test_the_reference_foresight_the_evidence_and_the_room_reach_the_term_from_the_options(
        planar):
    """``scan_reference_s``, ``scan_evidence`` and ``scan_room`` reach the preset's scan
    and term; a negative value, or the reference's foresight or the room with the timed
    scan, is refused at the option's own name."""
    from wholearm.avoidance.gradient_flow import GradientFlow
    from wholearm.objective import SelfMotionTerm
    from wholearm.runtime import ControllerConfig

    ctl = ControllerConfig().slave_controller(planar)
    for kw, ref, ev, room in (({}, 0.0, 0.0, 0.0),
                              ({"scan_reference_s": 0.5, "scan_evidence": 0.01,
                                "scan_room": 0.3}, 0.5, 0.01, 0.3)):
        f = GradientFlow(planar.n, **kw)
        f.reset(planar, ctl, 0.002)
        (term,) = [t for t in f.extra if isinstance(t, SelfMotionTerm)]
        assert term.scanner.reference_s == ref and term.evidence == ev
        assert term.scanner.room == room
    for kw, name in (({"scan_reference_s": -1.0}, "scan_reference_s"),
                     ({"scan_evidence": -0.1}, "scan_evidence"),
                     ({"scan_room": -0.1}, "scan_room"),
                     ({"scan_room": 0.3, "scan_timed": True}, "scan_room"),
                     ({"scan_reference_s": 0.5, "scan_timed": True}, "scan_reference_s")):
        with pytest.raises(ParameterError) as err:
            f = GradientFlow(planar.n, **kw)
            f.reset(planar, ctl, 0.002)
        assert err.value.parameter == name


def test_the_room_keeps_the_arm_away_from_a_blocked_stretch_of_its_self_motion(planar):
    """``room``: a posture ranks by the lowest score within ``room`` of its last-link angle
    along its branch. An obstacle blocks a stretch of the curve 0.75 rad of phi from the
    arm's posture, which itself scores the cap: the plain scan stays; with 0.5 rad of room
    the posture ranks by the nearer, lower scores and the scan goes the other way, to a
    posture whose whole stretch of room scores the cap. The erosion is the window's
    minimum over reached samples, circular, and nothing with room 0."""
    from wholearm.planar import PlanarArm
    from wholearm.self_motion import SelfMotionScan

    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    roomy = SelfMotionScan(arm, q_limit=2.618, room=0.5)
    x = np.array([0.05, -0.30])
    Q, reached, _ = plain.scores(x, np.zeros((0, 3)), np.zeros(0))
    p = arm.joint_origins(Q[0, 200])[2]
    ob, radii = np.array([[p[0] + 0.15, p[1], 0.0]]), np.array([0.02])
    _, _, V = plain.scores(x, ob, radii)
    i0 = 208
    assert reached[0, i0] and V[0, i0] >= plain.cap
    low = [i for i in range(150, 251) if reached[0, i] and V[0, i] < 0.03]
    assert low and min(abs(i0 - i) for i in low) > roomy._room_w  # beyond the room
    a, b = plain.scan(Q[0, i0], x, ob, radii), roomy.scan(Q[0, i0], x, ob, radii)
    assert a.direction == 0 and a.current == plain.cap
    E = roomy.eroded(V, reached)
    assert b.current == pytest.approx(E[0, i0]) and b.current < 0.07
    assert b.direction == 1 and b.score >= roomy.cap - 1e-12
    w = roomy._room_w
    for i in (i0, 120, 259):  # the window's minimum over the reached samples
        win = [(i + k) % plain.P for k in range(-w, w + 1)]
        win = [j for j in win if reached[0, j]]
        assert E[0, i] == min(V[0, j] for j in win)
    np.testing.assert_array_equal(plain.eroded(V, reached), V)
    # the grid is circular: with every sample reached, the first sample's window holds the
    # last w ones, and a window never crosses to the other branch
    G = np.vstack([np.arange(plain.P, dtype=float), np.full(plain.P, 5.0)])
    G[0, -1] = -1.0
    E = roomy.eroded(G, np.ones((2, plain.P), bool))
    assert E[0, 0] == -1.0 and E[0, w - 1] == -1.0 and E[0, w] == 0.0
    assert E[0, plain.P - 1 - w] == -1.0 and E[0, plain.P - 2 - w] == plain.P - 2 - 2 * w
    assert np.all(E[1] == 5.0)
    tiny = SelfMotionScan(arm, room=1e-4)  # below half a grid step: still one sample
    assert tiny._room_w == 1
    for bad in (-0.1, 4.0, float("nan")):
        with pytest.raises(ParameterError) as err:
            SelfMotionScan(arm, room=bad)
        assert err.value.parameter == "room"
    with pytest.raises(ParameterError):
        SelfMotionScan(arm, room=0.5, arrival_speed=1.5)


def test_the_scan_arguments_table_names_the_terms_arguments_and_the_flows_options(planar):
    """``SCAN_ARGUMENTS`` (the one statement of which option gives which argument of the
    scan's term): every argument is one of ``SelfMotionTerm``'s, every option one of the
    flow's, and the term built from the options holds each value; a parameter error the
    term raises for an argument carries its option's name."""
    import inspect

    from wholearm.avoidance.gradient_flow import SCAN_ARGUMENTS, GradientFlow
    from wholearm.objective import SelfMotionTerm
    from wholearm.runtime import ControllerConfig

    params = inspect.signature(SelfMotionTerm.__init__).parameters
    fields = set(GradientFlow(planar.n).options)  # every option, resolved
    for arg, (opt, cast) in SCAN_ARGUMENTS.items():
        assert arg in params, arg
        assert opt in fields, opt
        assert cast in (float, int, bool)
    ctl = ControllerConfig().slave_controller(planar)
    f = GradientFlow(planar.n, self_motion_chunks=5, drive_lead_s=0.25, scan_cap=0.1)
    f.reset(planar, ctl, 0.002)
    (term,) = [t for t in f.extra if isinstance(t, SelfMotionTerm)]
    assert (term.chunks, term.drive_lead, term.scanner.cap) == (5, 0.25, 0.1)
    for kw, name in (({"self_motion_chunks": 10_000}, "self_motion_chunks"),
                     ({"drive_lead_s": 0.0}, "drive_lead_s"),
                     ({"scan_cap": 0.0}, "scan_cap")):
        with pytest.raises(ParameterError) as err:
            g = GradientFlow(planar.n, **kw)
            g.reset(planar, ctl, 0.002)
        assert err.value.parameter == name
