"""The scripted supervisor: when it takes over and lets go, what it steers (against the closed
form of pure pursuit on a straight boundary), its seeded noise, and that its steering brings a
simulated vehicle back; the command MUX."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tracker
from hardware.mux import mux
from hardware.sim import maps, run
from hardware.sim.agents import SessionAgent
from hardware.sim.metrics import distance_to_boundaries
from hardware.sim.supervisor import ScriptedSupervisor
from hardware.sim.vehicle import PlanarVehicle, VehicleParams


def _frames(sup, ys, dt=0.1, x0=10.0, heading=0.0, **kw):
    return [sup.update(k * dt, x0 + 0.5 * k, y, heading, **kw) for k, y in enumerate(ys)]


def test_it_takes_over_only_after_the_reaction_delay(line_map):
    sup = ScriptedSupervisor(line_map, threshold=3.0, reaction_delay=0.5, noise=0.0)
    out = _frames(sup, [5.0] * 10)
    # astray from t = 0: still watching at 0.0-0.4 s, steering from 0.5 s on
    assert [d.intervening for d in out] == [False] * 5 + [True] * 5
    assert all(d.command is None for d in out[:5])
    assert all(d.command is not None and d.command < 0 for d in out[5:])  # right, towards y=0
    assert out[0].distance == pytest.approx(5.0)


def test_excursions_shorter_than_the_delay_are_tolerated(line_map):
    sup = ScriptedSupervisor(line_map, threshold=3.0, reaction_delay=0.5, noise=0.0)
    # 0.4 s astray, back under the threshold, astray again: the clock restarts each time
    ys = [4.0] * 5 + [2.0] + [4.0] * 5 + [2.5] + [4.0] * 6
    out = _frames(sup, ys)
    flags = [d.intervening for d in out]
    assert not any(flags[:12])
    assert flags[12:] == [False] * 5 + [True]


def test_it_lets_go_only_within_the_release_tolerance(line_map):
    sup = ScriptedSupervisor(line_map, threshold=3.0, reaction_delay=0.0, release=1.0,
                             noise=0.0)
    # hysteresis: between the release tolerance and the threshold it keeps steering
    out = _frames(sup, [4.0, 2.5, 1.5, 1.01, 1.0, 2.0, 2.9, 3.1])
    assert [d.intervening for d in out] == [True, True, True, True, False, False, False, True]


def test_teleoperation_steers_on_every_frame(line_map):
    sup = ScriptedSupervisor(line_map, noise=0.0)
    out = _frames(sup, [0.0, 0.2, -0.3, 0.0], teleoperate=True)
    assert all(d.intervening and d.command is not None for d in out)


def test_steering_is_pure_pursuit_of_the_boundary_ahead(line_map):
    veh = VehicleParams(speed=5.0, max_turn_rate=0.8)
    sup = ScriptedSupervisor(line_map, lookahead=8.0, noise=0.0, vehicle=veh)
    # at (50, 5) heading east the target is (58, 0): bearing atan2(-5, 8), distance sqrt(89);
    # the arc through it has curvature 2 sin(alpha) / L, a turn rate of v times that
    np.testing.assert_allclose(sup.target(50.0, 5.0), [58.0, 0.0], atol=1e-12)
    alpha = math.atan2(-5.0, 8.0)
    expected = 2 * 5.0 * math.sin(alpha) / math.sqrt(89.0) / 0.8
    assert sup.steering(50.0, 5.0, 0.0) == pytest.approx(expected, rel=1e-12)
    # mirrored side, and saturation when heading away
    assert sup.steering(50.0, -5.0, 0.0) == pytest.approx(-expected, rel=1e-12)
    assert sup.steering(50.0, 5.0, math.pi / 2) == -1.0
    # flying west the target is behind on the left: a full left turn, which heads south
    assert sup.steering(50.0, 5.0, math.pi) == 1.0


def test_noise_is_bounded_and_seeded(line_map):
    def commands(seed):
        sup = ScriptedSupervisor(line_map, reaction_delay=0.0, noise=0.2, noise_memory=0.5,
                                 seed=seed)
        out = _frames(sup, np.linspace(-2.0, 2.0, 200), teleoperate=True)
        clean = np.array([sup.steering(10.0 + 0.5 * k, y, 0.0)
                          for k, y in enumerate(np.linspace(-2.0, 2.0, 200))])
        return np.array([d.command for d in out]), clean

    a, clean = commands(7)
    b, _ = commands(7)
    c, _ = commands(8)
    np.testing.assert_array_equal(a, b)                       # same seed, same commands
    assert not np.allclose(a, c)                               # another seed, other noise
    dev = a - clean
    assert np.abs(dev).max() <= 0.2 + 1e-12 and np.abs(dev).max() > 0.1
    assert np.all(np.abs(a) <= 1.0)
    # a Generator can be passed instead of an int
    g = ScriptedSupervisor(line_map, noise=0.2, noise_memory=0.5,
                           seed=np.random.default_rng(7))
    out = _frames(g, np.linspace(-2.0, 2.0, 200), teleoperate=True)
    np.testing.assert_array_equal([d.command for d in out], a)


def test_the_teleoperation_error_is_an_ornstein_uhlenbeck_process(line_map):
    # closed form of the stationary process: s.d. sigma, lag-h correlation exp(-h dt / tau)
    sigma, tau, dt = 2.0, 4.0, 0.1
    sup = ScriptedSupervisor(line_map, teleop_error=sigma, teleop_memory=tau, seed=3)
    x = np.array([sup._teleop_offset(k * dt) for k in range(200_000)])
    assert x.std() == pytest.approx(sigma, rel=0.03)
    for h in (1, 10, 40):
        rho = np.corrcoef(x[:-h], x[h:])[0, 1]
        assert rho == pytest.approx(math.exp(-h * dt / tau), abs=0.03)


def test_the_teleoperation_error_moves_the_aim_sideways_only_when_teleoperating(line_map):
    def commands(err, **kw):
        sup = ScriptedSupervisor(line_map, reaction_delay=0.0, noise=0.0, teleop_error=err,
                                 seed=1)
        return np.array([d.command for d in _frames(sup, np.full(60, 1.0), **kw)])

    exact = commands(0.0, teleoperate=True)
    aimed = commands(2.0, teleoperate=True)
    assert np.abs(aimed - exact).max() > 0.05
    # steering back after a take-over aims at the exact boundary, whatever the setting
    np.testing.assert_array_equal(commands(2.0, teleoperate=True, with_teleop_error=False), exact)
    sup = ScriptedSupervisor(line_map, teleop_error=2.0, seed=1)
    # the aimed-for point is offset to the left of the course direction (+y here)
    np.testing.assert_allclose(sup.target(50.0, 1.0, offset=1.5), [58.0, 1.5], atol=1e-12)


@pytest.mark.parametrize("kw, word", [({"threshold": 0.0}, "threshold"),
                                      ({"release": 3.0}, "release"),
                                      ({"reaction_delay": -1.0}, "reaction_delay"),
                                      ({"noise": 2.0}, "noise"),
                                      ({"noise_memory": 1.0}, "noise_memory"),
                                      ({"max_steer": 1.5}, "max_steer"),
                                      ({"lookahead": float("nan")}, "lookahead"),
                                      ({"teleop_error": -1.0}, "teleop_error"),
                                      ({"teleop_memory": 0.0}, "teleop_memory"),
                                      ({"seed": -1}, "seed")])
def test_bad_settings_name_the_parameter(line_map, kw, word):
    with pytest.raises(ValueError, match=word):
        ScriptedSupervisor(line_map, **kw)


def test_its_steering_brings_a_vehicle_back_in_the_simulator():
    # closed loop on a generated coast: the vehicle starts 10 m inland, parallel to the shore
    m = maps.generate("coastline", seed=1, length=200.0)
    veh_p = VehicleParams()
    x, y, h = m.route_pose(20.0)
    x0, y0 = x - 10.0 * math.sin(h), y + 10.0 * math.cos(h)   # 10 m to the left of the coast
    veh = PlanarVehicle(veh_p, x0, y0, h)
    sup = ScriptedSupervisor(m, seed=0)
    dist, flags = [], []
    for k in range(250):
        st = veh.state
        d = sup.update(k * veh_p.dt, st.x, st.y, st.heading)
        if d.intervening:
            veh.command(d.command * veh_p.max_turn_rate)
        else:
            veh.command(0.0)                                   # an agent that flies straight
        dist.append(d.distance)
        flags.append(d.intervening)
        veh.step()
    dist, flags = np.array(dist), np.array(flags)
    assert dist[0] == pytest.approx(10.0, abs=0.5)
    first = int(np.argmax(flags))
    assert first == 5                                           # after the 0.5 s delay
    released = first + int(np.argmin(flags[first:]))
    assert flags[first:released].all() and not flags[released]
    assert released - first < 60                                # back within 6 s
    assert dist[released] <= sup.release
    # against the ground truth, independently of the supervisor's own distance
    st = veh.state
    assert np.isfinite(distance_to_boundaries(np.array([[st.x, st.y]]), m.boundaries)[0])
    # on the curvy coast the straight-flying agent strays again and again; the supervisor takes
    # over each time and keeps it inside the off-course monitor's 6 m
    takeovers = np.count_nonzero(np.diff(flags.astype(int)) == 1)
    assert takeovers >= 2
    assert dist[released:].max() < 6.0


def _spinner() -> SessionAgent:
    # a tracker whose law ignores the boundary and always asks for a gentle left turn (a
    # circle of 21 m radius)
    p = tracker.TrackerParams(control=tracker.ControlParams.from_dict({"bias": 0.3}))
    return SessionAgent("spinner", lambda _seg: p)


def test_supervised_session_keeps_a_bad_agent_on_course_and_logs_the_mux():
    m = maps.generate("coastline", seed=0, length=140.0)
    alone = run.run_session(m, 25.0, agent=_spinner())
    sup = ScriptedSupervisor(m, seed=3)
    helped = run.run_session(m, 25.0, agent=_spinner(), supervisor=sup)
    assert alone.metrics.n_resets >= 1 and alone.metrics.intervention_ratio == 0.0
    assert helped.metrics.n_resets == 0
    assert 0.3 < helped.metrics.intervention_ratio < 0.95
    assert helped.metrics.mean_distance < alone.metrics.mean_distance / 2
    tr, fr = helped.trajectory, helped.frames
    on = fr["intervening"].to_numpy() == 1
    # the supervisor's command is the one sent while it intervenes, the agent's otherwise;
    # the agent's own command stays in the log throughout
    sent = tr["turn_rate"].to_numpy() / VehicleParams().max_turn_rate
    np.testing.assert_allclose(sent[on], tr["supervisor_command"].to_numpy()[on])
    ok = fr["agent_ok"].to_numpy() == 1
    np.testing.assert_allclose(sent[~on & ok], tr["command"].to_numpy()[~on & ok])
    assert tr["supervisor_command"][~on].isna().all()
    assert (tr["command"][on & ok] == 0.3).all()
    assert helped.supervisor == sup.parameters()


def test_mux_rule():
    assert mux(0.3, None).command == 0.3 and mux(0.3, None).source == "agent"
    out = mux(0.3, -0.5)
    assert out.command == -0.5 and out.intervening and out.agent_command == 0.3
    assert mux(None, -0.5).command == -0.5
    none = mux(None, None)
    assert none.command is None and none.source == "none" and not none.intervening
    with pytest.raises(ValueError, match="supervisor_command"):
        mux(0.1, float("nan"))


def test_display_shows_the_supervisors_arrow_only_while_it_steers():
    from hardware.sim.agents import make_agent
    from tracker.overlay import HUMAN_COLOR

    m = maps.course(seed=0, segment_length=25.0)
    shown = []
    res = run.run_session(m, 3.0, agent=make_agent("const"), supervisor=ScriptedSupervisor(m),
                          on_frame=shown.append)
    on = res.frames["intervening"].to_numpy() == 1
    assert 0 < on.sum() < len(on)

    def green_px(img):
        # inside the camera pane, away from its border and the "SUPERVISOR STEERING" label
        pane = img[40:350, 10:470].astype(int)
        return int(np.all(np.abs(pane - np.array(HUMAN_COLOR)) <= 10, axis=2).sum())

    counts = np.array([green_px(f) for f in shown])
    assert np.all(counts[on] >= 100)
    assert np.all(counts[~on] == 0)


def test_a_vehicle_standing_still_on_the_boundary_is_taken_over(line_map):
    sup = ScriptedSupervisor(line_map, reaction_delay=0.5, noise=0.0)
    # on the line but stopped (the agent sent nothing for a while): astray all the same
    out = [sup.update(0.1 * k, 10.0, 0.5, 0.0, stalled=True) for k in range(7)]
    assert [d.intervening for d in out] == [False] * 5 + [True] * 2
    # it lets go once the vehicle moves again within the tolerance
    assert not sup.update(0.7, 10.5, 0.5, 0.0, stalled=False).intervening
