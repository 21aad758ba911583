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
HALF_FOOTPRINT = min(DownwardCamera().footprint_size) / 2  # 13 m at the default 30 m altitude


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
        assert m.tracking_accuracy >= 0.8, (name, m)
        assert m.n_resets == 0, (name, m)


def test_wrong_appearance_measurably_fails(good_and_wrong):
    name, good, wrong = good_and_wrong
    d_good = np.mean([m.mean_distance for m in good])
    d_wrong = np.mean([m.mean_distance for m in wrong])
    assert d_wrong > 3 * d_good and d_wrong > 5.0, (name, d_good, d_wrong)


def test_coverage_and_tracking_accuracy_separate_good_settings_from_bad(good_and_wrong):
    # the off-course monitor resets a tracker that stays more than 6 m from every boundary,
    # and the time lost costs coverage (20 s sessions over a route 20 m longer than flown)
    name, good, wrong = good_and_wrong
    for g, w in zip(good, wrong):
        assert g.coverage >= 0.85 and w.coverage <= 0.6, (name, g, w)
        assert g.tracking_accuracy > w.tracking_accuracy + 0.2, (name, g, w)
        assert w.n_resets >= 1, (name, w)


def test_highway_wrong_edge_no_longer_scores_full_coverage():
    # hue sees only the crop borders, 8 m beside the road: under the old defaults (40 m
    # altitude, a 46 m x 35 m footprint; reset beyond 15 m) the road stayed in view and in
    # range, so following the wrong edge scored full coverage
    from hardware.sim.metrics import OffCourseMonitor

    m = maps.generate("highway", seed=0, length=120.0)
    old = run.run_session(m, SECONDS, appearance="hue", camera=DownwardCamera(altitude=40.0),
                          monitor=OffCourseMonitor(m, threshold=15.0)).metrics
    new = run.run_session(m, SECONDS, appearance="hue").metrics
    assert old.coverage > 0.9 and old.n_resets == 0 and old.mean_distance > 5.0
    assert new.coverage < 0.6 and new.n_resets >= 1 and new.tracking_accuracy < 0.3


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
    w, h = run._Display.frame_size(DownwardCamera(), 3)
    assert ok and frame.shape == (h, w, 3) and w == 2 * 480 + 4 and 360 + 20 < h < 360 + 80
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


def test_display_has_a_colour_legend_under_both_panes():
    from tracker.overlay import AGENT_COLOR, HUMAN_COLOR, LINE_COLOR

    m = maps.generate("coastline", seed=0, length=60.0)
    shown = []
    run.run_session(m, 0.3, on_frame=shown.append)
    frame = shown[0]
    w, h = run._Display.frame_size(DownwardCamera(), 3)
    assert frame.shape == (h, w, 3)
    strip = frame[360:].astype(int)
    left, right = strip[:, :480], strip[:, 484:]

    def has(img, colour):
        return np.all(np.abs(img - np.array(colour)) <= 10, axis=2).sum() >= 10

    for colour in (LINE_COLOR, AGENT_COLOR, HUMAN_COLOR):
        assert has(left, colour)
    # the supervisor's arrow and the seen course share Figure 3-1's green, each in its own pane
    for colour in (LINE_COLOR, AGENT_COLOR):
        assert not has(right, colour)
    for colour in (run.MAP_SEEN, run.MAP_UNSEEN, run.MAP_TRUTH, run.MAP_PATH,
                   run.MAP_FOOTPRINT):
        assert has(right, colour)


@pytest.mark.parametrize("altitude, share", [(30.0, 0.25), (40.0, 0.33)])
def test_seen_share_at_the_start_is_half_a_footprint_of_the_route(altitude, share):
    # the "covered 34 %" at t = 0 of a 10 s session: the first frame already sees the route up
    # to half a footprint ahead; on the nearly straight highway that is 13.0 m (17.3 m at the
    # former 40 m altitude) of the 52.5 m route
    cam = DownwardCamera(altitude=altitude)
    m = maps.generate("highway", seed=0, length=52.5)
    d = run._Display(m, cam)
    d.mark(cam.footprint(*m.start_pose))
    ahead = cam.footprint_size[1] / 2
    assert d.covered.mean() == pytest.approx(ahead / m.route_length, abs=0.5 / m.route_length)
    assert d.covered.mean() == pytest.approx(share, abs=0.01)


def test_seen_share_counts_route_samples_inside_any_footprint():
    # on a curvy coast, against OpenCV's point-in-polygon test as the oracle
    m = maps.generate("coastline", seed=3, length=80.0)
    cam = DownwardCamera()
    res = run.run_session(m, 6.0)
    d = run._Display(m, cam)
    for fp in res.footprints[::7]:
        d.mark(fp)
    inside = np.zeros(len(d.route_samples), bool)
    for fp in res.footprints[::7]:
        poly = fp.astype(np.float32).reshape(-1, 1, 2)
        inside |= np.array([cv2.pointPolygonTest(poly, (float(x), float(y)), False) >= 0
                            for x, y in d.route_samples])
    assert 0.2 < inside.mean() < 0.9
    np.testing.assert_array_equal(d.covered, inside)


def test_map_png_legend_beside_the_map_and_truth_under_the_path():
    m = maps.generate("coastline", seed=0, length=60.0)
    res = run.run_session(m, 6.0)
    fig = run._map_figure(res)
    fig.canvas.draw()
    ax = fig.axes[0]
    legend = ax.get_legend()
    assert legend.get_window_extent().x0 > ax.get_window_extent().x1   # to the right of it
    truth = [ln for ln in ax.lines if ln.get_label() == "ground truth"][0]
    path = [ln for ln in ax.lines if ln.get_label() == "path"][0]
    # a band under a thin line: it shows on both sides of a path that lies on it
    assert truth.get_zorder() < path.get_zorder()
    assert truth.get_linewidth() > 2.5 * path.get_linewidth()
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts[:3] == ["ground truth", "start", "path"]
