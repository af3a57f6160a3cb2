"""Sensor geometry: the fisheye lens, the receptive fields and the rotation conventions.

Everything here follows docs/conventions.md (sections 1-6) and is the single source of truth for the
image size, the lens and the cell layout; other modules import these names rather than retype them.

Camera frame: X forward (optical axis), Y right, Z up. A pixel at (col u, row v) has
r = hypot(u - c, v - c) / 120, off-axis angle theta = r * 92.5 deg, psi = atan2(v - c, u - c) and
ray = (cos theta, sin theta cos psi, -sin theta sin psi).
"""

from __future__ import annotations

import numpy as np

IMAGE_SIZE = 240                      # pixels, square
FOV_DEG = 185.0                       # full field of view of the fisheye (paper)
HALF_FOV_DEG = FOV_DEG / 2.0          # 92.5 deg at the rim of the image circle
CIRCLE_RADIUS_PX = IMAGE_SIZE / 2.0   # image circle diameter is the full 240 px
CENTRE_PX = (IMAGE_SIZE - 1) / 2.0    # 119.5: the optical axis falls between four pixels
#: a pixel's centre from its top-left corner: pixel (row r, col c) is drawn at (c + 0.5, r + 0.5) with the
#: origin at the top-left corner of the top-left pixel (pyqtgraph's image item, Foxglove's annotations)
PIXEL_CENTRE = 0.5

N_VS = 10
N_HS = 3
N_CELLS = N_VS + N_HS                 # dendritic vector: VS1..VS10, HSN, HSE, HSS
CELL_NAMES = tuple([f"VS{k}" for k in range(1, N_VS + 1)] + ["HSN", "HSE", "HSS"])
VS_BAND_PX = IMAGE_SIZE // N_VS       # VS_k integrates columns [24(k-1), 24k)
HS_BAND_PX = IMAGE_SIZE // N_HS       # HSN, HSE, HSS integrate rows [0,80), [80,160), [160,240)
VS_SPACING_DEG = FOV_DEG / N_VS       # 18.5 deg between VS cell centres
#: azimuth of VS cell k's centre, phi_k = -92.5 + 18.5 (k - 0.5), k = 1..10
VS_CENTRES_DEG = -HALF_FOV_DEG + VS_SPACING_DEG * (np.arange(1, N_VS + 1) - 0.5)


def pixel_polar() -> tuple[np.ndarray, np.ndarray]:
    """Normalised radius r and polar angle psi (rad) of every pixel, each (240, 240) float64."""
    v, u = np.mgrid[0:IMAGE_SIZE, 0:IMAGE_SIZE].astype(np.float64)
    du, dv = u - CENTRE_PX, v - CENTRE_PX
    return np.hypot(du, dv) / CIRCLE_RADIUS_PX, np.arctan2(dv, du)


def circle_mask() -> np.ndarray:
    """True for pixels inside the image circle (r <= 1); outside is dark and in no receptive field."""
    r, _ = pixel_polar()
    return r <= 1.0


def pixel_rays() -> np.ndarray:
    """Unit viewing ray of every pixel in the camera frame, (240, 240, 3) float64."""
    r, psi = pixel_polar()
    theta = np.deg2rad(r * HALF_FOV_DEG)
    s = np.sin(theta)
    return np.stack([np.cos(theta), s * np.cos(psi), -s * np.sin(psi)], axis=-1)


def ray_to_pixel(rays: np.ndarray) -> np.ndarray:
    """Inverse of the lens: (..., 3) camera-frame rays to (..., 2) (col u, row v) pixel coordinates."""
    rays = np.asarray(rays, dtype=np.float64)
    x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
    theta = np.arctan2(np.hypot(y, z), x)
    rho = np.rad2deg(theta) / HALF_FOV_DEG * CIRCLE_RADIUS_PX
    psi = np.arctan2(-z, y)
    return np.stack([CENTRE_PX + rho * np.cos(psi), CENTRE_PX + rho * np.sin(psi)], axis=-1)


def direction(azimuth_deg, elevation_deg) -> np.ndarray:
    """Unit vector for azimuth (from forward, positive right) and elevation (positive up)."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def axis_vector(axis_deg: float) -> np.ndarray:
    """Equatorial rotation axis at azimuth axis_deg: a = (cos, sin, 0)."""
    return direction(axis_deg, 0.0)


def rotation_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Right-handed rotation by angle_rad about the unit vector axis (Rodrigues), 3x3 float64."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


def receptive_field_index() -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel index of the VS cell (0..9) and HS cell (0..2) whose field holds it; -1 outside.

    These are the FPGA's "Boolean maps" (paper 3.3.2): one VS and one HS field per pixel inside the
    image circle.
    """
    inside = circle_mask()
    cols = np.broadcast_to(np.arange(IMAGE_SIZE) // VS_BAND_PX, (IMAGE_SIZE, IMAGE_SIZE))
    rows = np.broadcast_to((np.arange(IMAGE_SIZE) // HS_BAND_PX)[:, None], (IMAGE_SIZE, IMAGE_SIZE))
    vs = np.where(inside, cols, -1).astype(np.int8)
    hs = np.where(inside, rows, -1).astype(np.int8)
    return vs, hs


# --- two cameras (docs/conventions.md section 9) ---------------------------------------------------
N_CAMERAS = 2
#: camera-to-body rotation of each camera: camera 0's frame is the body frame; camera 1 looks
#: backward, its frame camera 0's turned 180 deg about Z (X1 = -X, Y1 = -Y, Z1 = Z)
CAMERA_MOUNTS = (np.eye(3), np.diag([-1.0, -1.0, 1.0]))
#: a body rotation (axis azimuth theta, rate omega) reads (theta, CAMERA_RATE_SIGN[i] * omega) in
#: camera i's own frame: camera 1 names the same line from its other end
CAMERA_RATE_SIGN = (1.0, -1.0)
#: azimuth of camera i's forward direction in the body frame
CAMERA_YAW_DEG = (0.0, 180.0)


def body_azimuth(camera: int, azimuth_deg):
    """A camera-frame azimuth (deg) as a body-frame azimuth in [-180, 180)."""
    return (np.asarray(azimuth_deg, dtype=np.float64) + CAMERA_YAW_DEG[camera] + 180.0) % 360.0 - 180.0
