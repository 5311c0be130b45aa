"""The planner on synthetic programs, against closed forms, a plain-loop reference of the passes,
the GRBL/Klipper junction formula written out per junction, Ruckig, and sampled axis limits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pcbgantry.errors import InputError
from pcbgantry.machine import default_machine
from pcbgantry.motion.moves import DWELL, PRINT, RETRACT, TRAVEL, Moves
from pcbgantry.motion.planner import TABLE_COLUMNS, plan_moves
from pcbgantry.motion.trajectory import sample


def polyline(points, kind=PRINT, feed=100.0, radius=np.inf, source="test.gcode:1"):
    p = np.asarray(points, dtype=float)
    n = len(p) - 1
    return Moves(p[:-1].copy(), p[1:].copy(), np.full(n, kind, np.int8), np.full(n, float(feed)),
                 np.zeros(n, np.int32), np.full(n, float(radius)), np.zeros(n), [source])


def machine_with(**axis_changes):
    m = default_machine()
    return dataclasses.replace(m, axes=tuple(dataclasses.replace(a, **axis_changes) for a in m.axes))


def zigzag(n=60, pitch=0.3, width=10.0, z=10.0):
    pts = []
    for i in range(n):
        y = i * pitch
        pts += [(0.0, y, z), (width, y, z)] if i % 2 == 0 else [(width, y, z), (0.0, y, z)]
    return polyline(pts, feed=150.0)


def arc_chords(r=2.0, cx=50.0, cy=50.0, z=10.0, tol=0.002, turns=1.0):
    theta = 2 * math.pi * turns
    nseg = max(int(math.floor(theta * r / 2 / math.sqrt(tol * (2 * r - tol)))), 8)  # GRBL
    a = np.linspace(0, theta, nseg + 1)
    pts = np.c_[cx + r * np.cos(a), cy + r * np.sin(a), np.full(nseg + 1, z)]
    return polyline(pts, feed=150.0, radius=r)


def random_polyline(rng, n=300, step=3.0, z_frac=0.1):
    d = rng.normal(size=(n, 3)) * [1, 1, z_frac]
    d *= (rng.uniform(0.01, 1.0, n) * step / np.linalg.norm(d, axis=1))[:, None]
    pts = np.vstack([[100, 100, 30], 100 + np.cumsum(d, axis=0) * [1, 1, 1]])
    return polyline(pts, feed=rng.uniform(20, 200))


def program(rng):
    """A mixed program: travel, plunge, zigzag print, retract, dwell, arcs, random moves."""
    parts = [polyline([(0, 0, 12), (5, 5, 12)], kind=TRAVEL, feed=150),
             polyline([(5, 5, 12), (5, 5, 10)], kind=RETRACT - 1, feed=5),  # PLUNGE
             zigzag(), polyline([(0, 17.7, 10), (0, 17.7, 12)], kind=RETRACT, feed=10)]
    dwell = Moves(np.array([[0, 17.7, 12.0]]), np.array([[0, 17.7, 12.0]]), np.array([DWELL], np.int8),
                  np.array([0.0]), np.zeros(1, np.int32), np.array([np.inf]), np.array([0.3]), ["dwell"])
    parts += [dwell, arc_chords(), random_polyline(rng)]
    return Moves.concat(parts)


# -- references written independently of the planner ------------------------------------------

def reference_caps(mv, machine, jd=0.01):
    """Junction caps (mm/s) by the GRBL/Klipper formula, one junction at a time."""
    vmax = np.array([a.v_max_mm_s for a in machine.axes])
    amax = np.array([a.a_max_mm_s2 for a in machine.axes])
    n = len(mv)
    u, a, vl, L = [], [], [], []
    for i in range(n):
        d = mv.end[i] - mv.start[i]
        length = float(np.linalg.norm(d))
        ui = d / length if length > 0 else np.zeros(3)
        lim_a = min(amax[k] / abs(ui[k]) for k in range(3) if ui[k] != 0) if length > 0 else 0.0
        lim_v = min([mv.feed[i]] + [vmax[k] / abs(ui[k]) for k in range(3) if ui[k] != 0]) if length > 0 else 0.0
        if np.isfinite(mv.arc_radius[i]):
            lim_v = min(lim_v, math.sqrt(lim_a * mv.arc_radius[i]))
        u.append(ui), a.append(lim_a), vl.append(lim_v), L.append(length)
    caps = [0.0]
    for i in range(1, n):
        if mv.kind[i] != mv.kind[i - 1] or DWELL in (mv.kind[i], mv.kind[i - 1]):
            caps.append(0.0)
            continue
        c2 = min(vl[i - 1], vl[i]) ** 2
        cos_t = -float(np.dot(u[i - 1], u[i]))
        s = math.sqrt(max(0.5 * (1 - cos_t), 0))
        c = math.sqrt(max(0.5 * (1 + cos_t), 0))
        if 1 - s > 0 and c > 0:
            c2 = min(c2, s / (1 - s) * jd * min(a[i - 1], a[i]),
                     0.5 * L[i - 1] * a[i - 1] * s / c, 0.5 * L[i] * a[i] * s / c)
        caps.append(math.sqrt(c2))
    caps.append(0.0)
    return np.array(caps), np.array(a), np.array(vl), np.array(L)


def reference_passes(caps, a, L):
    """The recurrences as plain loops: backward, then forward."""
    n = len(L)
    e = caps ** 2
    e = e.copy()
    for i in range(n - 1, -1, -1):
        e[i] = min(e[i], e[i + 1] + 2 * a[i] * L[i])
    for i in range(1, n + 1):
        e[i] = min(e[i], e[i - 1] + 2 * a[i - 1] * L[i - 1])
    return np.sqrt(e)


# -- tests ------------------------------------------------------------------------------------


def test_collinear_segments_lookahead_vs_rest():
    """design.md: 100 collinear 0.5 mm segments at a = 1 m/s^2: 0.45 s as one move, 4.47 s rest."""
    m = machine_with(a_max_mm_s2=1000.0, v_max_mm_s=1e4)
    x = np.arange(101) * 0.5
    mv = polyline(np.c_[x, np.zeros(101), np.zeros(101)], feed=1e4)
    look = plan_moves(mv, m, profile="lookahead", blend_s=0.0)
    rest = plan_moves(mv, m, profile="rest", blend_s=0.0)
    assert look.cycle_time == pytest.approx(2 * math.sqrt(50 / 1000), rel=1e-12)        # 0.447 s
    assert rest.cycle_time == pytest.approx(100 * 2 * math.sqrt(0.5 / 1000), rel=1e-12)  # 4.47 s
    assert round(look.cycle_time, 2) == 0.45 and round(rest.cycle_time, 2) == 4.47
    # rest with the paper's blend: each move takes t_f = 2 sqrt(D/a + h^2/3)
    h = 0.005
    rest_b = plan_moves(mv, m, profile="rest", blend_s=h)
    assert rest_b.cycle_time == pytest.approx(100 * 2 * math.sqrt(0.5 / 1000 + h * h / 3), rel=1e-12)


@pytest.mark.parametrize("mode", ["lookahead", "rest"])
@pytest.mark.parametrize("blend", [0.0, None, 0.02])
def test_no_axis_limit_exceeded_when_sampled(mode, blend):
    rng = np.random.default_rng(5)
    mv = program(rng)
    m = default_machine()
    plan = plan_moves(mv, m, profile=mode, blend_s=blend)
    traj = sample(plan, m, 20000.0)
    vmax = np.array([a.v_max_mm_s for a in m.axes]) / 1000.0
    amax = np.array([a.a_max_mm_s2 for a in m.axes]) / 1000.0
    assert np.all(np.abs(traj.qd) <= vmax * (1 + 1e-9))
    assert np.all(np.abs(traj.qdd) <= amax * (1 + 1e-9))
    # the plan itself: peak speed per axis and path acceleration per axis
    assert np.all(plan.v_peak[:, None] * np.abs(plan.u) <= vmax * 1000 * (1 + 1e-12))
    assert np.all(plan.a[:, None] * np.abs(plan.u) <= amax * 1000 * (1 + 1e-12))
    assert np.all(plan.v_peak <= plan.v_limit * (1 + 1e-12) + (plan.kind == DWELL))


def test_junction_speeds_respect_caps_and_match_loop_reference():
    rng = np.random.default_rng(9)
    mv = program(rng)
    m = default_machine()
    plan = plan_moves(mv, m, blend_s=0.0)
    caps, a, vl, L = reference_caps(mv, m)
    np.testing.assert_allclose(plan.junction_cap, caps, rtol=1e-12, atol=1e-12)
    vj = np.r_[plan.v_entry, plan.v_exit[-1]]
    assert np.all(vj <= caps * (1 + 1e-12) + 1e-12)
    np.testing.assert_array_equal(plan.v_exit[:-1], plan.v_entry[1:])
    ref = reference_passes(caps, a, L)
    np.testing.assert_allclose(vj, ref, rtol=1e-10, atol=1e-9)
    assert plan.v_entry[0] == 0 and plan.v_exit[-1] == 0


def test_passes_match_loop_on_random_long_program():
    rng = np.random.default_rng(21)
    n = 3000
    c = rng.uniform(0, 200, n + 1)
    c[0] = c[-1] = 0
    c[rng.uniform(size=n + 1) < 0.05] = 0
    a = rng.uniform(100, 5000, n)
    L = 10 ** rng.uniform(-3, 1, n)
    from pcbgantry.motion.planner import passes_v2
    got = np.sqrt(passes_v2(c ** 2, a, L))
    np.testing.assert_allclose(got, reference_passes(c, a, L), rtol=1e-11, atol=1e-9)


def test_lookahead_never_slower_than_rest():
    m = default_machine()
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        mv = random_polyline(rng, n=200)
        for blend in (0.0, None):
            look = plan_moves(mv, m, blend_s=blend)
            rest = plan_moves(mv, m, profile="rest", blend_s=blend)
            assert look.cycle_time <= rest.cycle_time * (1 + 1e-12)
            assert np.all(look.duration <= rest.duration * (1 + 1e-12) + 1e-15)


def test_durations_equal_ruckig_per_move():
    import ruckig  # a test dependency (pyproject [test])

    rng = np.random.default_rng(4)
    mv = program(rng)
    m = default_machine()
    plan = plan_moves(mv, m, blend_s=0.0)
    otg, inp, tr = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.max_jerk = [float("inf")]
    for i in np.flatnonzero(plan.kind != DWELL):
        inp.current_position, inp.target_position = [0.0], [float(plan.length[i]) * (1 + 1e-12)]
        inp.current_velocity, inp.target_velocity = [float(plan.v_entry[i])], [float(plan.v_exit[i])]
        inp.max_velocity, inp.max_acceleration = [float(plan.v_limit[i])], [float(plan.a[i])]
        assert otg.calculate(inp, tr) == ruckig.Result.Working
        assert abs(tr.duration - plan.duration[i]) < 1e-9, i


def test_cycle_time_is_sum_of_closed_forms_and_table():
    rng = np.random.default_rng(2)
    mv = program(rng)
    plan = plan_moves(mv, default_machine())
    assert plan.cycle_time == pytest.approx(math.fsum(plan.duration), rel=1e-12)
    np.testing.assert_allclose(plan.t_start[1:], np.cumsum(plan.duration)[:-1], rtol=1e-12)
    cols = plan.table()
    assert tuple(cols) == TABLE_COLUMNS
    assert all(len(v) == len(plan) for v in cols.values())
    tk = plan.time_by_kind()
    assert sum(tk.values()) == pytest.approx(plan.cycle_time, rel=1e-12)
    assert set(tk) >= {"print", "travel", "dwell"}
    assert tk["dwell"] == pytest.approx(0.3)


def test_to_csv(tmp_path):
    plan = plan_moves(zigzag(5), default_machine())
    p = tmp_path / "plan.csv"
    plan.to_csv(p)
    lines = p.read_text().splitlines()
    assert lines[0] == ",".join(TABLE_COLUMNS)
    assert len(lines) == len(plan) + 1
    assert lines[1].split(",")[1] == "print"


def test_dwell_and_kind_changes_are_stops():
    rng = np.random.default_rng(3)
    mv = program(rng)
    plan = plan_moves(mv, default_machine())
    d = np.flatnonzero(plan.kind == DWELL)
    assert len(d) == 1
    i = d[0]
    assert plan.duration[i] == pytest.approx(0.3) and plan.length[i] == 0
    assert plan.v_exit[i - 1] == 0 and plan.v_entry[i + 1] == 0
    change = np.flatnonzero(plan.kind[1:] != plan.kind[:-1])
    assert np.all(plan.v_exit[change] == 0) and np.all(plan.junction_cap[change + 1] == 0)


def test_z_only_moves_get_z_limits_and_arcs_are_capped():
    m = default_machine()
    mv = polyline([(0, 0, 10), (0, 0, 40)], kind=RETRACT, feed=100.0)
    plan = plan_moves(mv, m)
    assert plan.v_limit[0] == 20.0 and plan.a[0] == 500.0
    arc = arc_chords(r=0.5)
    plan = plan_moves(arc, m)
    a = plan.a
    v_axes = 1 / np.max(np.abs(plan.u) / [150, 150, 20], axis=1)
    np.testing.assert_allclose(plan.v_limit, np.minimum(np.minimum(150.0, v_axes), np.sqrt(a * 0.5)))
    assert np.all(plan.v_limit < 150.0)   # sqrt(3000 * 0.5) = 38.7 mm/s binds
    assert np.all(plan.v_peak <= np.sqrt(a * 0.5) * (1 + 1e-12))
    # a diagonal move: v = min_i v_i / |u_i|, a = min_i a_i / |u_i|
    plan = plan_moves(polyline([(0, 0, 10), (30, 40, 10)], feed=1e9), m)
    assert plan.v_limit[0] == pytest.approx(150 / 0.8) and plan.a[0] == pytest.approx(3000 / 0.8)


def test_zero_length_moves_dropped_and_counted():
    mv = polyline([(0, 0, 0), (1, 0, 0), (1, 0, 0), (2, 0, 0), (2, 0, 0)], feed=50)
    plan = plan_moves(mv, default_machine())
    assert plan.n_dropped_zero_length == 2
    np.testing.assert_array_equal(plan.index, [0, 2])
    # collinear across the dropped row: no stop there
    assert plan.v_exit[0] > 0


def test_blend_clamped_and_jerk_sets_blend():
    m = default_machine()
    mv = zigzag(4)
    plan = plan_moves(mv, m, profile="rest", blend_s=10.0)  # far longer than any move allows
    assert np.all(plan.blend <= 10.0) and np.all(plan.blend > 0)
    assert np.all(np.isfinite(plan.duration))
    plan = plan_moves(polyline([(0, 0, 10), (100, 0, 10)]), m, profile="rest", jerk_mm_s3=3e5)
    assert plan.blend_asked[0] == pytest.approx(3000 / 3e5)
    assert plan.blend[0] == pytest.approx(3000 / 3e5)
    mj = machine_with(jerk_max_mm_s3=6e5)
    plan = plan_moves(polyline([(0, 0, 10), (100, 0, 10)]), mj, profile="rest")
    assert plan.blend_asked[0] == pytest.approx(3000 / 6e5)


@pytest.mark.parametrize("feed", [0.0, -5.0, float("nan")])
def test_bad_feed_is_an_input_error_naming_the_source(feed):
    mv = polyline([(0, 0, 0), (1, 0, 0), (2, 0, 0)], feed=50)
    mv.sources = ["a.gcode:3", "a.gcode:4"]
    mv.source = np.array([0, 1], np.int32)
    mv.feed[1] = feed
    with pytest.raises(InputError) as e:
        plan_moves(mv, default_machine())
    assert e.value.path == "a.gcode:4"
    assert "feed" in str(e.value)


def test_other_bad_input():
    m = default_machine()
    mv = polyline([(0, 0, 0), (np.nan, 0, 0)])
    with pytest.raises(InputError):
        plan_moves(mv, m)
    with pytest.raises(InputError):
        plan_moves(polyline([(0, 0, 0), (1, 0, 0)]), machine_with(a_max_mm_s2=0.0))
    with pytest.raises(InputError):
        plan_moves(polyline([(0, 0, 0), (1, 0, 0)]), machine_with(v_max_mm_s=-1.0))
    with pytest.raises(InputError):
        plan_moves(polyline([(0, 0, 0), (1, 0, 0)]), m, blend_s=-0.1)
    with pytest.raises(InputError):
        plan_moves(polyline([(0, 0, 0), (1, 0, 0)]), m, junction_deviation_mm=float("nan"))
    with pytest.raises(InputError):
        plan_moves(polyline([(0, 0, 0), (1, 0, 0)]), m, jerk_mm_s3=0.0)
    with pytest.raises(InputError):
        plan_moves(polyline([(0, 0, 0), (1, 0, 0)], radius=0.0), m)
    dw = Moves(np.zeros((1, 3)), np.zeros((1, 3)), np.array([DWELL], np.int8), np.zeros(1),
               np.zeros(1, np.int32), np.array([np.inf]), np.array([-1.0]), ["d.gcode:9"])
    with pytest.raises(InputError) as e:
        plan_moves(dw, m)
    assert e.value.path == "d.gcode:9"
    with pytest.raises(ValueError):
        plan_moves(dw, m, profile="fast")


def test_empty_program():
    plan = plan_moves(Moves(), default_machine())
    assert len(plan) == 0 and plan.cycle_time == 0.0
    assert len(sample(plan, default_machine(), 1000.0)) == 0


def test_profile_figure_and_speed_colours(tmp_path):
    from pcbgantry.render.profile_plot import profile_figure, speed_colours
    mv = polyline([(0, 0, 10), (1, 0, 10), (41, 0, 10)], feed=150.0)
    plan = plan_moves(mv, default_machine(), profile="rest")
    for i in range(len(plan)):            # a blended triangle, and one with a cruise
        out = profile_figure(plan, i, tmp_path / f"move{i}.png")
        assert (tmp_path / f"move{i}.png").stat().st_size > 1000 and out.endswith(".png")
    speed, rgba = speed_colours(plan)
    np.testing.assert_allclose(speed, plan.length / plan.duration)
    assert rgba.shape == (len(plan), 4)
    with pytest.raises(IndexError):
        profile_figure(plan, 5, tmp_path / "x.png")


def test_take_gives_those_moves_as_a_plan_of_their_own():
    plan = plan_moves(program(np.random.default_rng(5)), default_machine())
    rows = np.array([7, 0, len(plan) - 1, 40])
    sub = plan.take(rows)
    assert len(sub) == 4 and len(sub.profile) == 4
    for f in ("index", "kind", "t_start", "duration", "length", "v_entry", "v_peak", "v_exit", "a", "blend"):
        assert np.array_equal(getattr(sub, f), getattr(plan, f)[rows]), f
    assert np.array_equal(sub.junction_cap, np.r_[plan.junction_cap[rows], plan.junction_cap[rows[-1] + 1]])
    # the same motion: each move's profile evaluated at the same local times
    t = np.linspace(0, 1, 50)
    for k, i in enumerate(rows):
        tt = t * plan.profile.duration[i]
        got = sub.profile.evaluate(np.full(50, k), tt)
        want = plan.profile.evaluate(np.full(50, i), tt)
        for g, w in zip(got, want):
            assert np.array_equal(g, w)
    # and the same plan.csv rows
    full = plan.csv_bytes().decode().splitlines()
    part = sub.csv_bytes().decode().splitlines()
    assert part[0] == full[0] and part[1:] == [full[1 + i] for i in rows]
