"""Throughput of the boundary tracker (perception + control) against a naive reference.

Run: ``python benchmarks/tracker_bench.py [--frames N]``

Frames are pre-rendered views of a procedurally drawn curvy coastline (a moving downward camera
over one map), so every call sees a new frame object and the perception cache never helps.
Everything runs on one core (``cv2.setNumThreads(1)``, single-threaded BLAS) and is timed by
the process's CPU time, best of ``--repeat`` runs for both pipelines.

The reference is the straightforward pipeline one would write first: per-pixel feature
embedding in numpy, ``cv2.kmeans`` from k-means++ seeds on every frame (no carried-over
centroids), median filter, region merging with a Python loop over components, Canny edges and
``findContours`` for the longest edge, ``cv2.fitLine``, a search of 4001 samples along the line
for the in-frame point closest to straight ahead, and the same proportional law. The search is
vectorised with numpy: an earlier version looped over the samples in Python, which took about
half of the reference's time and doubled the reported speed-up; the benchmark still times that
loop once per resolution and checks that both searches return the same angle.

The thesis's pipeline ran at 10 Hz (§A.2.1), which is the budget quoted in the output.
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np

from tracker import (
    BoundaryTracker,
    ControlParams,
    PerceptionParams,
    TrackerParams,
)

BUDGET_HZ = 10.0


def make_world(size: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    coast = size / 2 + 0.08 * size * np.sin(yy / size * 9.0) + 0.04 * size * np.sin(yy / size * 23)
    water = xx < coast
    img = np.empty((size, size, 3))
    img[water] = (180, 100, 40)
    img[~water] = (60, 140, 80)
    img += rng.normal(0, 10, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def render_frames(world: np.ndarray, n: int, w: int, h: int) -> list[np.ndarray]:
    size = world.shape[0]
    scale = 320.0 / w  # same ground footprint at both resolutions
    frames = []
    for k in range(n):
        y = size * 0.85 - k * (0.7 * size / n)
        x = size / 2 + 0.08 * size * math.sin(y / size * 9.0)
        th = 0.3 * math.sin(k / 15.0)
        c, s = math.cos(th) * scale, math.sin(th) * scale
        cu, cv = (w - 1) / 2, (h - 1) / 2
        A = np.array([[c, s, x - c * cu - s * cv], [-s, c, y + s * cu - c * cv]])
        frames.append(cv2.warpAffine(world, A, (w, h), flags=cv2.INTER_LINEAR
                                     | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT))
    return frames


# ------------------------------------------------------------------------------------------
# naive reference pipeline
# ------------------------------------------------------------------------------------------
def _embed(frame: np.ndarray, appearance: str) -> np.ndarray:
    if appearance == "grayscale":
        g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
        return g.reshape(-1, 1)
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.float32)
    ang = hsv[:, 0] * np.float32(2 * np.pi / 180)
    if appearance == "hue":
        return np.column_stack([np.cos(ang), np.sin(ang)])
    chroma = hsv[:, 1] / 255.0 > 1.0 - 0.8 * hsv[:, 2] / 255.0
    out = np.zeros((hsv.shape[0], 3), np.float32)
    out[chroma, 0] = np.cos(ang[chroma])
    out[chroma, 1] = np.sin(ang[chroma])
    out[~chroma, 2] = 2.0 * hsv[~chroma, 2] / 255.0 - 1.0
    return out


def _merge_loop(mask: np.ndarray, keep: int) -> np.ndarray:
    for value, conn in ((255, 8), (0, 4)):
        sel = (mask == value).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(sel, connectivity=conn)
        comps = sorted(range(1, n), key=lambda i: -stats[i, cv2.CC_STAT_AREA])
        for i in comps[keep:]:
            mask[lab == i] = 255 - value
    return mask


def naive_step(frame: np.ndarray, appearance: str, kp: float) -> float | None:
    h, w = frame.shape[:2]
    x = _embed(frame, appearance)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 10, 1e-3)
    _, lab, _ = cv2.kmeans(x, 2, None, crit, 1, cv2.KMEANS_PP_CENTERS)
    mask = np.where(lab.reshape(h, w) == 0, 255, 0).astype(np.uint8)
    mask = cv2.medianBlur(mask, 5)
    mask = _merge_loop(mask, 1)
    ratio = np.count_nonzero(mask) / mask.size
    if not (0.015 <= ratio <= 0.975):
        return None
    edges = cv2.Canny(mask, 50, 150)
    edges[[0, -1], :] = 0
    edges[:, [0, -1]] = 0
    contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=len).reshape(-1, 2).astype(np.float32)
    vx, vy, x0, y0 = cv2.fitLine(c, cv2.DIST_L2, 0, 0.01, 0.01).ravel()
    best = _heading_target(vx, vy, x0, y0, w, h)
    return None if best is None else max(-1.0, min(1.0, kp * best))


def _heading_target(vx: float, vy: float, x0: float, y0: float, w: int, h: int
                    ) -> float | None:
    """Angle from straight ahead of the in-frame point of the line closest to ahead.

    Samples the line at 4001 points, all at once with numpy (a competent first version; a
    per-sample Python loop would make the reference slower than it needs to be).
    """
    t = np.linspace(-2 * max(h, w), 2 * max(h, w), 4001)
    px, py = x0 + t * vx, y0 + t * vy
    inside = (px >= 0) & (px <= w - 1) & (py >= 0) & (py <= h - 1)
    if not inside.any():
        return None
    ang = np.arctan2((w - 1) / 2 - px[inside], (h - 1) / 2 - py[inside])
    return float(ang[np.argmin(np.abs(ang))])


def _heading_target_loop(vx: float, vy: float, x0: float, y0: float, w: int, h: int
                         ) -> float | None:
    """The same search one sample at a time in Python (the earlier reference, kept to show
    what it cost and that the vectorised search returns the same angle)."""
    best = None
    for t in np.linspace(-2 * max(h, w), 2 * max(h, w), 4001):
        px, py = x0 + t * vx, y0 + t * vy
        if 0 <= px <= w - 1 and 0 <= py <= h - 1:
            ang = math.atan2((w - 1) / 2 - px, (h - 1) / 2 - py)
            if best is None or abs(ang) < abs(best):
                best = ang
    return best


def _fitted_lines(frames: list[np.ndarray]) -> list[tuple]:
    """The line each frame's naive pipeline fits (for timing the endpoint search alone)."""
    lines = []
    for f in frames:
        h, w = f.shape[:2]
        _, lab, _ = cv2.kmeans(_embed(f, "hue"), 2, None,
                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 10, 1e-3), 1,
                               cv2.KMEANS_PP_CENTERS)
        mask = _merge_loop(cv2.medianBlur(np.where(lab.reshape(h, w) == 0, 255, 0)
                                          .astype(np.uint8), 5), 1)
        contours, _ = cv2.findContours(cv2.Canny(mask, 50, 150), cv2.RETR_LIST,
                                       cv2.CHAIN_APPROX_NONE)
        if contours:
            c = max(contours, key=len).reshape(-1, 2).astype(np.float32)
            lines.append((*cv2.fitLine(c, cv2.DIST_L2, 0, 0.01, 0.01).ravel(), w, h))
    return lines


def _compare_searches(frames: list[np.ndarray]) -> None:
    lines = _fitted_lines(frames)
    t0 = _clock()
    loop = [_heading_target_loop(*ln) for ln in lines]
    t1 = _clock()
    vec = [_heading_target(*ln) for ln in lines]
    t2 = _clock()
    same = sum((a is None and b is None) or (a is not None and b is not None
                                             and abs(a - b) < 1e-9) for a, b in zip(loop, vec))
    w, h = frames[0].shape[1], frames[0].shape[0]
    print(f"{w}x{h:<6} naive endpoint search per frame: Python loop "
          f"{1e3 * (t1 - t0) / len(lines):.2f} ms, vectorised {1e3 * (t2 - t1) / len(lines):.3f} "
          f"ms; same angle on {same}/{len(lines)} frames")


# ------------------------------------------------------------------------------------------
def _clock() -> float:
    # CPU time of this process: everything runs on one thread, and other work on a shared
    # machine then slows neither side of the ratio
    return time.process_time()


def _rate(fn, frames, repeat: int) -> float:
    fn(frames[0])  # warm-up
    best = 0.0
    for _ in range(repeat):
        t0 = _clock()
        for f in frames:
            fn(f)
        best = max(best, len(frames) / (_clock() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    world = make_world(1400, seed=0)
    print(f"tracker benchmark, one core, {args.frames} distinct frames, best of {args.repeat} "
          f"(process CPU time), both pipelines")
    print(f"{'resolution':>10} {'appearance':>10} {'boundary':>8} {'ours fps':>9} "
          f"{'x 10 Hz':>8} {'naive fps':>9} {'speed-up':>8} {'ok %':>5}")
    for w, h in ((160, 120), (320, 240)):
        frames = render_frames(world, args.frames, w, h)
        for app in ("hue", "grayscale", "hue_value"):
            for boundary in ("edge", "strip"):
                params = TrackerParams(
                    perception=PerceptionParams(appearance=app, boundary=boundary),
                    control=ControlParams.pd(kp=1.0, kd=0.5))
                trk = BoundaryTracker(params)
                oks = [trk.step(f).ok for f in frames]
                trk.reset()
                ours = _rate(trk.step, frames, args.repeat)
                if boundary == "edge":
                    naive = _rate(lambda f, a=app: naive_step(f, a, 1.0), frames,
                                  args.repeat)
                    ref = f"{naive:9.0f} {ours / naive:7.1f}x"
                else:
                    ref = f"{'-':>9} {'-':>8}"
                print(f"{w}x{h:<6} {app:>10} {boundary:>8} {ours:9.0f} {ours / BUDGET_HZ:7.0f}x "
                      f"{ref} {100 * np.mean(oks):5.1f}")
        _compare_searches(frames)
        # control-only re-evaluation with cached perception (APEX refinement between frames)
        trk = BoundaryTracker()
        s = trk.state
        f = frames[len(frames) // 2]
        trk.evaluate(f, state=s)
        rng = np.random.default_rng(0)
        thetas = rng.normal(size=(2000, len(trk.CONTINUOUS_NAMES)))
        t0 = _clock()
        for th in thetas:
            trk.evaluate(f, state=s, continuous=th)
        rate = len(thetas) / (_clock() - t0)
        print(f"{w}x{h:<6} control-only re-evaluation on a cached frame: {rate:,.0f} /s")


if __name__ == "__main__":
    main()
