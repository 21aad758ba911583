"""Camera-view overlay for the supervisor display (§3.3.2, Figure 3-1).

Only three elements are drawn, to keep the view uncluttered: the detected boundary line (blue,
as in the thesis), the agent's steering arrow (orange) and, when the supervisor is steering, the
supervisor's arrow (green). The thesis draws both arrows blue, but then the agent's arrow and the
boundary line look alike, and in most frames of good tracking the arrow lies along the line; an
orange arrow stands out from the blue line, from blue water and from green or brown land. Every
element has a thin black outline so it stays visible on terrain of its own colour.

Arrows start at the robot's position in the image (centre for the planar view, bottom centre for
the frontal view) and point in the commanded turn direction: a command of 0 points straight up
(ahead), +1 points to the left, -1 to the right (angle = command * 90 degrees). The arrows are
drawn over the line, so the line shows on both sides of an arrow that lies along it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .agent import TrackResult
from .params import TrackerInputError

__all__ = ["AGENT_COLOR", "HUMAN_COLOR", "LINE_COLOR", "OUTLINE_COLOR", "draw_overlay"]

#: BGR colours of the overlay elements.
LINE_COLOR = (255, 0, 0)
AGENT_COLOR = (0, 140, 255)
HUMAN_COLOR = (0, 200, 0)
OUTLINE_COLOR = (0, 0, 0)


def _arrow(img: np.ndarray, origin: np.ndarray, cmd: float, length: float,
           color: tuple[int, int, int], thickness: int) -> None:
    ang = float(cmd) * math.pi / 2.0
    tip = origin + length * np.array([-math.sin(ang), -math.cos(ang)])
    a, b = (round(origin[0]), round(origin[1])), (round(tip[0]), round(tip[1]))
    cv2.arrowedLine(img, a, b, OUTLINE_COLOR, thickness + 2, cv2.LINE_AA, 0, 0.25)
    cv2.arrowedLine(img, a, b, color, thickness, cv2.LINE_AA, 0, 0.25)


def draw_overlay(frame: np.ndarray, result: TrackResult, agent_cmd: float | None,
                 human_cmd: float | None = None) -> np.ndarray:
    """Draw the tracker's state on a copy of the camera frame.

    Parameters
    ----------
    frame : ndarray, shape (h, w, 3), uint8
        BGR frame the result was computed on (not modified).
    result : TrackResult
        Tracker output for this frame; its boundary line is drawn when ``result.ok``.
    agent_cmd : float or None
        The agent's command as actually proposed (e.g. after trust-based alteration); None
        draws no agent arrow. Normalised turn rate, positive = left.
    human_cmd : float or None
        The supervisor's command when intervening; None draws no supervisor arrow.

    Returns
    -------
    ndarray, shape (h, w, 3), uint8
    """
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
            or frame.shape[2] != 3:
        raise ValueError("frame must be a BGR uint8 array of shape (h, w, 3)")
    if not isinstance(result, TrackResult):
        raise TrackerInputError(
            f"result must be a TrackResult, got {type(result).__name__}")
    if tuple(frame.shape[:2]) != tuple(result.frame_shape):
        raise ValueError(f"frame shape {frame.shape[:2]} does not match the result's "
                         f"{result.frame_shape}")
    for name, v in (("agent_cmd", agent_cmd), ("human_cmd", human_cmd)):
        if v is not None and not math.isfinite(float(v)):
            raise ValueError(f"{name}={v!r} must be finite or None")
    out = frame.copy()
    h, w = out.shape[:2]
    thick = max(1, round(min(h, w) / 80))
    if result.ok and result.line is not None:
        a, b = result.line.ends
        pa, pb = (round(a[0]), round(a[1])), (round(b[0]), round(b[1]))
        # a thin dark outline keeps the blue line visible over blue terrain (water)
        cv2.line(out, pa, pb, OUTLINE_COLOR, thick + 2, cv2.LINE_AA)
        cv2.line(out, pa, pb, LINE_COLOR, thick, cv2.LINE_AA)
    origin = np.asarray(result.perception.origin, dtype=np.float64)
    length = 0.35 * min(h, w)
    if agent_cmd is not None:
        _arrow(out, origin, agent_cmd, length, AGENT_COLOR, thick + 1)
    if human_cmd is not None:
        _arrow(out, origin, human_cmd, 0.8 * length, HUMAN_COLOR, thick + 1)
    return out
