"""Synthetic camera views of a :class:`~hardware.sim.maps.Map`.

Two cameras ride on the planar vehicle:

:class:`DownwardCamera`
    The aerial robot's gimballed camera looking straight down (thesis §2.6.2, Figure A-1 left).
    At altitude ``h`` with horizontal field of view ``fov`` the image of width ``W`` pixels
    covers ``2 h tan(fov / 2)`` metres of ground, so one camera pixel spans
    ``m_c = 2 h tan(fov / 2) / W`` metres.  The vehicle sits at the image centre and its heading
    points to the top of the image.  Camera pixel ``(i, j)`` (column, row; integer = pixel
    centre) sees the world point::

        P = p + m_c [(i - c_x) r + (c_y - j) f],   f = (cos th, sin th),  r = (sin th, -cos th)

    which is affine in ``(i, j)``; composed with the map's own affine pixel grid it gives the one
    :func:`cv2.warpAffine` that renders a frame.

:class:`FrontalCamera`
    A ground robot's forward-looking camera at height ``h``, pitched down by ``pitch`` and
    panned by ``pan`` (positive to the left) relative to the heading (§3.4.2, Figure A-1
    right).  The ground plane maps to the image by the homography ``K [r1 r2 -R C]`` of a
    pinhole camera; one :func:`cv2.warpPerspective` renders the ground and rows above the
    horizon (or beyond ``max_range``) are painted as sky.

Both offer ``world_to_pixel`` (the forward projection, for geometry checks and overlays) and
``footprint`` (the ground polygon in view, for the coverage metric).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .maps import Map


def _check_resolution(res: tuple[int, int], name: str) -> tuple[int, int]:
    if len(res) != 2 or not all(isinstance(v, (int, np.integer)) and v >= 2 for v in res):
        raise ValueError(f"{name}.resolution must be (width, height) integers >= 2, got {res!r}")
    return int(res[0]), int(res[1])


def _pose_axes(heading: float) -> tuple[np.ndarray, np.ndarray]:
    f = np.array([math.cos(heading), math.sin(heading)])
    r = np.array([math.sin(heading), -math.cos(heading)])
    return f, r


@dataclass(frozen=True)
class DownwardCamera:
    """A nadir camera on the planar vehicle.

    Parameters
    ----------
    altitude : float
        Height above ground in metres. The default 30 m with the default 60 deg gives a
        34.6 m x 26.0 m footprint, the smallest of those tried (20-40 m) at which the tracker's
        default settings followed every terrain on seeds 0-3 (see :mod:`hardware.sim`,
        "Defaults").
    fov : float
        Horizontal field of view in degrees, in ``(0, 180)``.
    resolution : tuple of int
        ``(width, height)`` in pixels, e.g. ``(160, 120)`` or ``(320, 240)``.
    border_value : tuple of int
        BGR colour of ground outside the map.
    """

    altitude: float = 30.0
    fov: float = 60.0
    resolution: tuple[int, int] = (160, 120)
    border_value: tuple[int, int, int] = (0, 0, 0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.altitude) and self.altitude > 0):
            raise ValueError(f"DownwardCamera.altitude must be positive, got {self.altitude}")
        if not (math.isfinite(self.fov) and 0 < self.fov < 180):
            raise ValueError(f"DownwardCamera.fov must be in (0, 180) degrees, got {self.fov}")
        object.__setattr__(self, "resolution",
                           _check_resolution(tuple(self.resolution), "DownwardCamera"))

    @property
    def metres_per_pixel(self) -> float:
        """Ground size of one camera pixel, ``2 h tan(fov/2) / W``."""
        return 2 * self.altitude * math.tan(math.radians(self.fov) / 2) / self.resolution[0]

    @property
    def footprint_size(self) -> tuple[float, float]:
        """Ground ``(width, height)`` of the image in metres (across and along the heading)."""
        m = self.metres_per_pixel
        return self.resolution[0] * m, self.resolution[1] * m

    @property
    def centre(self) -> tuple[float, float]:
        """Pixel coordinates ``(c_x, c_y)`` of the vehicle in the image."""
        return (self.resolution[0] - 1) / 2.0, (self.resolution[1] - 1) / 2.0

    def camera_to_map(self, map_: Map, x: float, y: float, heading: float) -> np.ndarray:
        """The (2, 3) affine matrix from camera pixels ``(i, j, 1)`` to map pixels ``(u, v)``."""
        k = self.metres_per_pixel / map_.metres_per_pixel
        s, c = math.sin(heading), math.cos(heading)
        cx, cy = self.centre
        mpp = map_.metres_per_pixel
        bu = x / mpp + k * (-cx * s + cy * c)
        bv = (map_.shape[0] - 1) - y / mpp - k * (cx * c + cy * s)
        return np.array([[k * s, -k * c, bu], [k * c, k * s, bv]])

    def render(self, map_: Map, x: float, y: float, heading: float) -> np.ndarray:
        """Synthesise the frame seen at pose ``(x, y, heading)``: (H, W, 3) uint8 BGR."""
        M = self.camera_to_map(map_, x, y, heading)
        return cv2.warpAffine(map_.image, M, self.resolution,
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=self.border_value)

    def world_to_pixel(self, x: float, y: float, heading: float, points: np.ndarray
                       ) -> np.ndarray:
        """Camera pixel coordinates ``(..., 2)`` (column, row) of world points ``(..., 2)``."""
        pts = np.asarray(points, dtype=np.float64)
        f, r = _pose_axes(heading)
        rel = pts - np.array([x, y])
        m = self.metres_per_pixel
        cx, cy = self.centre
        return np.stack([cx + rel @ r / m, cy - rel @ f / m], axis=-1)

    def pixel_to_world(self, x: float, y: float, heading: float, pixels: np.ndarray
                       ) -> np.ndarray:
        """World metres ``(..., 2)`` of camera pixels ``(..., 2)`` (column, row)."""
        ij = np.asarray(pixels, dtype=np.float64)
        f, r = _pose_axes(heading)
        m = self.metres_per_pixel
        cx, cy = self.centre
        a = (ij[..., 0:1] - cx) * m
        b = (cy - ij[..., 1:2]) * m
        return np.array([x, y]) + a * r + b * f

    def footprint(self, x: float, y: float, heading: float) -> np.ndarray:
        """World corners (4, 2) of the ground in view, counter-clockwise."""
        w, h = self.resolution
        corners = np.array([[-0.5, h - 0.5], [w - 0.5, h - 0.5], [w - 0.5, -0.5], [-0.5, -0.5]])
        return self.pixel_to_world(x, y, heading, corners)


@dataclass(frozen=True)
class FrontalCamera:
    """A forward-looking pinhole camera above the ground plane.

    Parameters
    ----------
    height : float
        Height of the optical centre above ground, metres.
    pitch : float
        Downward tilt of the optical axis in degrees, in ``(0, 90]``.
    pan : float
        Yaw of the camera relative to the heading in degrees, positive to the left.
    fov : float
        Horizontal field of view in degrees.
    resolution : tuple of int
        ``(width, height)`` in pixels.
    max_range : float
        Ground beyond this horizontal distance (metres) is drawn as sky/haze.
    sky_value : tuple of int
        BGR colour of the sky.
    """

    height: float = 1.5
    pitch: float = 30.0
    pan: float = 0.0
    fov: float = 70.0
    resolution: tuple[int, int] = (160, 120)
    max_range: float = 40.0
    sky_value: tuple[int, int, int] = (235, 206, 170)
    _sky: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.height) and self.height > 0):
            raise ValueError(f"FrontalCamera.height must be positive, got {self.height}")
        if not (math.isfinite(self.pitch) and 0 < self.pitch <= 90):
            raise ValueError(f"FrontalCamera.pitch must be in (0, 90] degrees, got {self.pitch}")
        if not math.isfinite(self.pan):
            raise ValueError(f"FrontalCamera.pan must be finite, got {self.pan}")
        if not (math.isfinite(self.fov) and 0 < self.fov < 180):
            raise ValueError(f"FrontalCamera.fov must be in (0, 180) degrees, got {self.fov}")
        if not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"FrontalCamera.max_range must be positive, got {self.max_range}")
        res = _check_resolution(tuple(self.resolution), "FrontalCamera")
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "_sky", self._sky_mask())

    @property
    def focal(self) -> float:
        """Focal length in pixels, ``(W / 2) / tan(fov / 2)``."""
        return self.resolution[0] / 2 / math.tan(math.radians(self.fov) / 2)

    @property
    def centre(self) -> tuple[float, float]:
        """Principal point ``(c_x, c_y)`` in pixels."""
        return (self.resolution[0] - 1) / 2.0, (self.resolution[1] - 1) / 2.0

    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        cx, cy = self.centre
        f = self.focal
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def rotation(self, heading: float) -> np.ndarray:
        """World-to-camera rotation (rows: camera right, down, forward axes in world)."""
        psi = heading + math.radians(self.pan)
        phi = math.radians(self.pitch)
        right = np.array([math.sin(psi), -math.cos(psi), 0.0])
        fwd = np.array([math.cos(phi) * math.cos(psi), math.cos(phi) * math.sin(psi),
                        -math.sin(phi)])
        down = np.cross(fwd, right)
        return np.stack([right, down, fwd])

    def ground_homography(self, x: float, y: float, heading: float) -> np.ndarray:
        """3x3 homography from ground-plane world metres ``(X, Y, 1)`` to camera pixels."""
        R = self.rotation(heading)
        C = np.array([x, y, self.height])
        return self.K() @ np.column_stack([R[:, 0], R[:, 1], -R @ C])

    def _sky_mask(self) -> np.ndarray:
        # without roll the sky/ground split depends only on the row and not on the pose
        w, h = self.resolution
        cx, cy = self.centre
        f = self.focal
        phi = math.radians(self.pitch)
        jj, ii = np.mgrid[0:h, 0:w].astype(np.float64)
        # ray in camera-aligned level frame: forward, left, up components
        a = (ii - cx) / f
        b = (jj - cy) / f
        up = -math.sin(phi) - math.cos(phi) * b
        fwd = math.cos(phi) - math.sin(phi) * b
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(up < 0, self.height / -up, np.inf)
        horiz = t * np.hypot(fwd, a)
        return ~(horiz <= self.max_range)

    @property
    def sky_mask(self) -> np.ndarray:
        """Boolean (H, W) mask of pixels that do not see ground within ``max_range``."""
        return self._sky

    def render(self, map_: Map, x: float, y: float, heading: float) -> np.ndarray:
        """Synthesise the frontal frame at pose ``(x, y, heading)``: (H, W, 3) uint8 BGR."""
        mpp = map_.metres_per_pixel
        T = np.array([[mpp, 0.0, 0.0], [0.0, -mpp, mpp * (map_.shape[0] - 1)], [0.0, 0.0, 1.0]])
        H_img_map = self.ground_homography(x, y, heading) @ T
        frame = cv2.warpPerspective(map_.image, np.linalg.inv(H_img_map), self.resolution,
                                    flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        frame[self._sky] = self.sky_value
        return frame

    def world_to_pixel(self, x: float, y: float, heading: float, points: np.ndarray
                       ) -> np.ndarray:
        """Camera pixels ``(..., 2)`` of ground points ``(..., 2)``; NaN for points behind."""
        pts = np.asarray(points, dtype=np.float64)
        Hg = self.ground_homography(x, y, heading)
        hom = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1) @ Hg.T
        z = hom[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(z > 0, hom[..., :2] / z, np.nan)
        return out

    def pixel_to_world(self, x: float, y: float, heading: float, pixels: np.ndarray
                       ) -> np.ndarray:
        """Ground points ``(..., 2)`` seen at pixels ``(..., 2)`` (below the horizon only)."""
        ij = np.asarray(pixels, dtype=np.float64)
        Hinv = np.linalg.inv(self.ground_homography(x, y, heading))
        hom = np.concatenate([ij, np.ones(ij.shape[:-1] + (1,))], axis=-1) @ Hinv.T
        return hom[..., :2] / hom[..., 2:3]

    def footprint(self, x: float, y: float, heading: float) -> np.ndarray:
        """World corners (4, 2) of the visible ground trapezoid, counter-clockwise."""
        w, h = self.resolution
        ground_rows = np.nonzero(~self._sky.all(axis=1))[0]
        if ground_rows.size == 0:
            raise ValueError("FrontalCamera sees no ground within max_range")
        top = float(ground_rows[0])
        corners = np.array([[-0.5, h - 0.5], [w - 0.5, h - 0.5], [w - 0.5, top], [-0.5, top]])
        return self.pixel_to_world(x, y, heading, corners)
