"""Simulated human trust: closed forms of its dynamics, critique and report rules by hand."""

import dataclasses

import numpy as np
import pytest

from hardware.sim.human import ANCHORS, ARCHETYPES, HumanTrust, Person, sample_person


def run(person, seconds, distance, intervening=False, dt=0.01, seed=0):
    h = HumanTrust(person, np.random.default_rng(seed))
    for _ in range(int(round(seconds / dt))):
        h.experience(dt, distance, intervening)
    return h


def test_good_tracking_gains_trust_as_the_closed_form_says():
    p = Person(initial=0.2, gain=0.05, forgetting=0.0)
    h = run(p, 20.0, distance=0.0, dt=0.001)
    # dt/dt = gain (1 - t): t(T) = 1 - (1 - t0) exp(-gain T)
    assert h.value == pytest.approx(1 - 0.8 * np.exp(-0.05 * 20.0), abs=1e-4)


def test_failure_loses_trust_and_faster_than_success_gains_it():
    p = Person(initial=0.5, gain=0.02, loss=0.08, forgetting=0.0)
    lost = run(p, 10.0, distance=10.0, dt=0.001)
    assert lost.value == pytest.approx(0.5 * np.exp(-0.08 * 10.0), abs=1e-4)
    gained = run(p, 10.0, distance=0.0)
    assert 0.5 - lost.value > gained.value - 0.5 > 0


def test_forgetting_relaxes_toward_propensity_and_takeover_only_decays():
    p = Person(initial=0.9, propensity=0.3, gain=0.0, loss=0.0, forgetting=0.1)
    h = run(p, 10.0, distance=0.0, dt=0.001)
    assert h.value == pytest.approx(0.3 + 0.6 * np.exp(-1.0), abs=1e-4)
    q = Person(initial=0.8, loss=0.1, takeover_loss=0.5, forgetting=0.0)
    steering = run(q, 10.0, distance=0.0, intervening=True, dt=0.001)
    assert steering.value == pytest.approx(0.8 * np.exp(-0.05 * 10.0), abs=1e-4)


def test_trust_stays_in_the_unit_interval_under_extreme_rates():
    p = Person(gain=500.0, loss=500.0, forgetting=500.0)
    rng = np.random.default_rng(1)
    h = HumanTrust(p, rng)
    for d in rng.uniform(0, 10, 500):
        assert 0.0 <= h.experience(0.1, d, bool(rng.random() < 0.3)) <= 1.0


def test_quality_and_takeover_distance():
    p = Person(good=1.0, tolerance=3.0, distrust=0.5)
    assert [p.quality(d) for d in (0.5, 1.0, 2.0, 3.0, 5.0)] == [1.0, 1.0, 0.5, 0.0, 0.0]
    assert p.takeover_distance(1.0) == 3.0 and p.takeover_distance(0.0) == 1.5


def test_critiques_follow_trust_changes_between_prompts():
    p = Person(misclick=0.0, gain=0.05, critique_step=0.03, prompt_gap=(5.0, 10.0))
    h = HumanTrust(p, np.random.default_rng(0))
    times, answers, now = [], [], 0.0
    for step in range(3000):                           # 300 s at 10 Hz
        now = step * 0.1
        if now < 100:
            h.experience(0.1, 0.0, False)              # tracking well: trust rises
        elif now < 200:
            h.experience(0.1, 10.0, False)             # failing: trust falls
        c = h.critique(now)
        if c is not None:
            times.append(now)
            answers.append(c)
    gaps = np.diff(times)
    assert gaps.min() >= 5.0 - 1e-9 and gaps.max() <= 10.0 + 0.1 + 1e-9
    a, t = np.array(answers), np.array(times)
    assert set(a[(t > 5) & (t < 20)]) == {1.0}        # still gaining noticeably
    assert set(a[(t > 105) & (t < 135)]) == {-1.0}
    assert set(a[t > 215]) == {0.0}                    # flat (only slow forgetting)


def test_misclicks_happen_at_their_rate():
    p = Person(misclick=0.2, forgetting=0.0, prompt_gap=(1.0, 1.0))
    h = HumanTrust(p, np.random.default_rng(3))
    answers = [h.critique(float(s)) for s in range(1, 4001)]
    answers = np.array([a for a in answers if a is not None])
    rate = np.mean(answers != 0.0)
    n = answers.size
    assert abs(rate - 0.2) < 4 * np.sqrt(0.2 * 0.8 / n)


def test_session_report_is_peak_end_and_anchored():
    p = Person(initial=0.8, loss=0.1, gain=0.0, forgetting=0.0, anchor=0.0, report_noise=0.0,
               peak=0.3, end=0.5)
    h = HumanTrust(p, np.random.default_rng(0))
    seen = [0.8]
    for d in [10.0] * 30 + [0.0] * 30:
        seen.append(h.experience(0.1, d, False))
    seen = np.array(seen)
    want = 0.5 * seen[-1] + 0.3 * seen.min() + 0.2 * seen.mean()
    assert h.session_end() == pytest.approx(want, rel=1e-12)
    anchored = HumanTrust(dataclasses.replace(p, anchor=1.0), np.random.default_rng(0))
    anchored.experience(0.1, 10.0, False)
    assert anchored.session_end() in ANCHORS


def test_sample_person_is_seeded_and_keeps_its_constraints():
    a, b = sample_person("cautious", seed=4), sample_person("cautious", seed=4)
    assert a == b and a != sample_person("cautious", seed=5)
    for name in ARCHETYPES:
        for s in range(20):
            person = sample_person(name, seed=s, spread=0.4)   # validated on construction
            assert person.archetype == name
    with pytest.raises(ValueError, match="archetype"):
        sample_person("reckless")


def test_person_rejects_bad_settings():
    with pytest.raises(ValueError, match="initial"):
        Person(initial=1.5)
    with pytest.raises(ValueError, match="release"):
        Person(release=2.0, tolerance=3.0, distrust=0.5)
    with pytest.raises(ValueError, match="peak"):
        Person(peak=0.6, end=0.6)


# -- the person at the gamepad ------------------------------------------------------------

from hardware.sim.human import SimulatedHuman  # noqa: E402


def frames(h, ys, dt=0.1):
    return [h.update(k * dt, 10.0 + 0.5 * k, y, 0.0) for k, y in enumerate(ys)]


def test_low_trust_steps_in_at_smaller_errors(line_map):
    base = Person(tolerance=3.0, distrust=0.5, reaction_delay=0.0, loss=0.0, gain=0.0,
                  forgetting=0.0, steer_noise=0.0)
    # trust 0.9 -> take over beyond 2.85 m; trust 0.2 -> beyond 1.8 m
    high = SimulatedHuman(line_map, dataclasses.replace(base, initial=0.9))
    low = SimulatedHuman(line_map, dataclasses.replace(base, initial=0.2))
    assert not frames(high, [2.5])[0].intervening
    d = frames(low, [2.5])[0]
    assert d.intervening and d.command < 0                # steering back toward y = 0


def test_reaction_delay_and_trust_dependent_hold(line_map):
    p = Person(initial=0.2, tolerance=3.0, distrust=0.5, reaction_delay=0.3, release=1.0,
               hold=1.0, loss=0.0, gain=0.0, forgetting=0.0, steer_noise=0.0)
    h = SimulatedHuman(line_map, p)
    out = frames(h, [4.0] * 5 + [0.5] * 11)
    flags = [d.intervening for d in out]
    # astray from 0.0 s: steps in at 0.3 s; back within 1 m at 0.5 s, holds 0.8 s (hold x
    # (1 - trust)), lets go at 1.3 s
    assert flags == [False] * 3 + [True] * 10 + [False] * 3


def test_the_person_loses_trust_when_the_robot_strays_and_is_seeded(line_map):
    p = sample_person("typical", seed=2)
    ys = [0.2] * 100 + [5.0] * 100 + [0.2] * 100
    a = SimulatedHuman(line_map, p, seed=7)
    trust = []
    for k, y in enumerate(ys):
        a.update(k * 0.1, 10 + 0.5 * k, y, 0.0)
        trust.append(a.trust.value)
    assert trust[199] < trust[99] - 0.05                   # lost trust while astray
    b = SimulatedHuman(line_map, p, seed=7)
    got = [b.update(k * 0.1, 10 + 0.5 * k, y, 0.0) for k, y in enumerate(ys)]
    again = SimulatedHuman(line_map, p, seed=7)
    assert got == [again.update(k * 0.1, 10 + 0.5 * k, y, 0.0) for k, y in enumerate(ys)]
    rating = b.rate_agent()
    assert 0.0 <= rating <= 1.0
    with pytest.raises(ValueError, match="no frames"):
        b.rate_agent()


def test_the_same_person_on_another_map_keeps_their_trust(line_map):
    h = SimulatedHuman(line_map, Person(initial=0.7), seed=3)
    frames(h, [5.0] * 30)
    other = h.on_map(line_map)
    assert other.trust is h.trust and other.trust.value < 0.7
    assert not other.intervening


def test_an_off_course_reset_does_not_start_a_new_rating_block(line_map):
    p = Person(steer_noise=0.0)
    a, b = SimulatedHuman(line_map, p, seed=1), SimulatedHuman(line_map, p, seed=1)
    frames(a, [0.2] * 20 + [5.0] * 20)
    frames(b, [0.2] * 20 + [5.0] * 20)
    b.reset()                                    # the simulator reset the vehicle
    assert a.rate_agent() == b.rate_agent()


def _teleoperated_distance(m, person, seed):
    """Mean distance to the boundary of a vehicle the person steers for 60 s (MANUAL)."""
    from hardware.sim.vehicle import PlanarVehicle, VehicleParams

    veh_p = VehicleParams()
    veh = PlanarVehicle(veh_p, *m.route_pose(5.0))
    human = SimulatedHuman(m, person, seed=seed)
    dist = []
    for k in range(600):
        st = veh.state
        d = human.update(k * veh_p.dt, st.x, st.y, st.heading, teleoperate=True)
        veh.command(d.command * veh_p.max_turn_rate)
        dist.append(d.distance)
        veh.step()
    return float(np.mean(dist[50:]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_teleoperating_people_track_the_boundary_less_precisely(seed):
    # on a coast, a person who perceives the boundary exactly stays within a few decimetres;
    # the default aiming error (2 m s.d.) keeps them about a metre off on average, near the
    # trackers' level; more error, farther off
    from hardware.sim import maps

    m = maps.generate("coastline", seed=seed, length=400.0)
    person = dataclasses.replace(ARCHETYPES["typical"], steer_noise=0.05)
    exact = _teleoperated_distance(m, dataclasses.replace(person, teleop_error=0.0), seed)
    default = _teleoperated_distance(m, person, seed)
    worse = _teleoperated_distance(m, dataclasses.replace(person, teleop_error=4.0), seed)
    assert exact < 0.5 < 0.8 < default < worse
