"""Closed-loop sessions: the tracker follows each terrain with fitting settings and fails with
a wrong appearance type; the frame log, files and CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from hardware.sim import maps, run
from hardware.sim.camera import DownwardCamera

SECONDS = 20.0
SEEDS = (0, 1)
HALF_FOOTPRINT = min(DownwardCamera().footprint_size) / 2  # about 17 m


def _session(name: str, seed: int, appearance: str | None) -> run.SimulationResult:
    m = maps.generate(name, seed=seed, length=5.0 * SECONDS + 20.0)
    return run.run_session(m, SECONDS, appearance=appearance)


@pytest.fixture(scope="module", params=maps.TERRAINS)
def good_and_wrong(request):
    name = request.param
    good = [_session(name, s, None).metrics for s in SEEDS]
    wrong = [_session(name, s, run.WRONG_APPEARANCE[name]).metrics for s in SEEDS]
    return name, good, wrong


def test_fitting_settings_follow_the_boundary(good_and_wrong):
    name, good, _ = good_and_wrong
    for m in good:
        # the boundary stays well inside the camera footprint and the agent rarely fails
        assert m.mean_distance < HALF_FOOTPRINT / 4, (name, m)
        assert m.failure_ratio <= 0.05, (name, m)
        assert m.coverage >= 0.85, (name, m)
        assert m.n_resets == 0, (name, m)


def test_wrong_appearance_measurably_fails(good_and_wrong):
    name, good, wrong = good_and_wrong
    d_good = np.mean([m.mean_distance for m in good])
    d_wrong = np.mean([m.mean_distance for m in wrong])
    assert d_wrong > 3 * d_good and d_wrong > 5.0, (name, d_good, d_wrong)


def test_frame_log_schema_and_task_switches():
    m = maps.course(seed=4, segment_length=45.0)
    res = run.run_session(m, 30.0, user="u1", session=3)
    f = res.frames
    assert list(f.columns) == list(run.FRAME_COLUMNS)
    assert (f["user"] == "u1").all() and (f["session"] == 3).all()
    assert f["time"].dtype == np.float64 and np.all(np.diff(f["time"]) > 0)
    for col in ("agent_ok", "intervening", "external"):
        assert f[col].dtype == np.int64 and set(f[col].unique()) <= {0, 1}
    assert (f["intervening"] == 0).all()
    assert f["critique"].isna().all() and f["feedback"].isna().all()
    # agent_ok mirrors whether the tracker produced a command
    assert np.array_equal(f["agent_ok"].to_numpy(),
                          res.trajectory["command"].notna().to_numpy().astype(int))
    # external marks the frames where the vehicle crosses into the next segment
    seg = res.trajectory["segment"].to_numpy()
    crossings = np.nonzero(np.diff(seg) != 0)[0] + 1
    assert len(crossings) == 2  # both task switches reached in 30 s at 5 m/s over 135 m
    resets = (res.trajectory["monitor"] == "reset").to_numpy()
    expected = np.zeros(len(f), int)
    expected[crossings] = 1
    expected[resets] = 1
    assert np.array_equal(f["external"].to_numpy(), expected)
    # per-segment metrics: one row per segment, frames add up
    sm = res.segment_metrics
    assert list(sm["terrain"]) == ["highway", "forest_path", "coastline"]
    assert sm["n_frames"].sum() == len(f)


def test_session_metrics_agree_with_the_trajectory():
    m = maps.generate("snow_ice", seed=2, length=60.0)
    res = run.run_session(m, 8.0)
    tr = res.trajectory
    # the vehicle moved at its set speed between frames (after the first command)
    step = np.hypot(np.diff(tr["x"]), np.diff(tr["y"]))
    np.testing.assert_allclose(step, 5.0 * 0.1, rtol=1e-3)
    from hardware.sim.metrics import distance_to_boundaries

    d = distance_to_boundaries(tr[["x", "y"]].to_numpy(), m.boundaries)
    assert res.metrics.mean_distance == pytest.approx(d.mean())
    np.testing.assert_allclose(tr["distance"], d)
    assert res.metrics.failure_ratio == pytest.approx(1 - res.frames["agent_ok"].mean())


def test_simulate_writes_its_files(tmp_path):
    res = run.simulate("fjord", 4.0, tmp_path, seed=1)
    files = res.files
    assert set(files) == {"video", "map", "frames", "trajectory", "metrics"}
    cap = cv2.VideoCapture(str(files["video"]))
    assert cap.isOpened()
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(res.frames) == 40
    ok, frame = cap.read()
    assert ok and frame.shape == (360, 2 * 480 + 4, 3)
    png = cv2.imread(str(files["map"]))
    assert png is not None and png.shape[1] > 800
    frames = pd.read_csv(files["frames"])
    assert list(frames.columns) == list(run.FRAME_COLUMNS)
    assert len(frames) == 40 and frames["critique"].isna().all()
    info = json.loads(files["metrics"].read_text())
    assert info["metrics"]["n_frames"] == 40
    assert info["tracker"][0]["appearance"] == "hue"
    assert pd.read_csv(files["trajectory"]).shape[0] == 40


def test_fixed_params_are_kept_for_the_whole_session():
    m = maps.course(seed=0, segments=("snow_ice", "coastline"), segment_length=25.0)
    p = run.default_tracker_params(m.segments[0], appearance="hue")
    seen = []

    def spy(seg):
        seen.append(seg.terrain)
        return p

    res = run.run_session(m, 8.0, tracker_params=spy)
    assert seen == ["snow_ice", "coastline"]  # re-chosen at the task switch
    assert len(res.frames) == 80
    with pytest.raises(ValueError, match="seconds"):
        run.run_session(m, 0.0)


@pytest.mark.parametrize("name", ["snow_ice", "highway"])
def test_frontal_camera_follows_the_boundary(name):
    from hardware.sim.vehicle import VehicleParams

    m = maps.generate(name, seed=0, length=40.0)
    res = run.run_session(m, 20.0, camera=run.default_frontal_camera(),
                          vehicle=VehicleParams(speed=1.5, max_turn_rate=0.6))
    # the frontal score is the heading error (§3.4.3); the exact distance is known here too
    assert np.degrees(res.metrics.heading_error) < 10.0
    assert res.metrics.mean_distance < 3.0
    assert res.metrics.failure_ratio <= 0.05


def test_cli_simulate(tmp_path, capsys):
    from analysis.cli import main

    out = tmp_path / "sim"
    code = main(["simulate", "--map", "snow_ice", "--seconds", "3", "--out", str(out),
                 "--no-video", "--resolution", "160x120"])
    assert code == 0
    text = capsys.readouterr().out
    assert "coverage" in text and "failure ratio" in text
    assert (out / "map.png").is_file() and (out / "frames.csv").is_file()
    assert not (out / "session.mp4").exists()
    assert main(["simulate", "--map", "snow_ice", "--seconds", "-1", "--out", str(out)]) == 2


@pytest.mark.parametrize("camera, seconds, need", [("downward", 5.0, 11.5),
                                                   ("downward", 10.0, 11.5),
                                                   ("frontal", 30.0, 38.1)])
def test_too_short_a_course_fails_early_with_the_minimum_duration(tmp_path, camera, seconds,
                                                                  need):
    # three segments of at least 20 m, the route 5 % longer than 5 m/s (1.5 m/s frontal) flies
    speed = 5.0 if camera == "downward" else 1.5
    assert 1.05 * speed * need >= 60.0 > 1.05 * speed * (need - 0.1)
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=rf"course' needs seconds >= {need:g} at {speed:g} m/s"):
        run.simulate("course", seconds, out, camera=camera, video=False)
    assert not out.exists()                      # nothing written


def test_the_shortest_course_runs_and_reaches_every_segment(tmp_path):
    res = run.simulate("course", 11.5, tmp_path, video=False)
    assert res.map.route_length == pytest.approx(60.4, abs=0.1)
    assert list(res.segment_metrics["terrain"]) == list(maps.COURSE_SEGMENTS)
    assert set(res.trajectory["segment"]) == {0, 1, 2}
    with pytest.raises(ValueError, match="course must be at least 60 m"):
        maps.generate("course", length=59.0)
