"""The simulated camera's true lens: the nominal equidistant fisheye with manufacturing tolerances.

The pipeline, its receptive fields and its calibration assume the nominal lens of
docs/conventions.md section 3 (geometry.pixel_rays). A real lens departs from it: its focal length
is off by a per cent or two and its optical axis does not fall exactly on the sensor's centre.
`Lens` describes such a lens for the renderers (render.FisheyeRenderer, world), which draw what
the true lens sees; the pipeline keeps the nominal one, and the mismatch is what a tolerance study
measures.

The true lens is the equidistant model with a perturbed centre and scale:

    cu = CENTRE_PX + du,  cv = CENTRE_PX + dv                the true optical centre
    r = hypot(u - cu, v - cv) / CIRCLE_RADIUS_PX
    theta = focal_scale * r * HALF_FOV_DEG                   the true off-axis angle
    psi = atan2(v - cv, u - cu)
    ray = (cos theta, sin theta cos psi, -sin theta sin psi)

focal_scale > 1 means more angle per pixel (a shorter focal length): the true field (theta <= 92.5
deg) then ends inside the nominal image circle, at r = 1 / focal_scale, and the pixels beyond it
are dark. A pixel is lit when it is inside the nominal image circle (the sensor's crop, which the
camera model keeps) and inside the true lens's field (`lit_mask`); every renderer writes 0 to the
other pixels.

The nominal lens (`NOMINAL_LENS`, `Lens()`) returns geometry's own arrays, so renderers that take
a lens keep their frames bit for bit with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import geometry

#: the range of focal scales a Lens accepts: a tolerance, not another lens
FOCAL_SCALE_RANGE = (0.8, 1.2)
#: the largest centre offset a Lens accepts, px in either direction
MAX_CENTRE_OFFSET_PX = 10.0


@dataclass(frozen=True, slots=True)
class Lens:
    """A true lens: the nominal equidistant fisheye scaled by ``focal_scale`` (true angle per pixel
    over the nominal; 1.02 is 2 % more angle per pixel) about a centre moved by
    ``centre_offset_px`` = (du, dv), the true optical centre minus geometry.CENTRE_PX (col, row)."""

    focal_scale: float = 1.0
    centre_offset_px: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        scale = self.focal_scale
        if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating, np.integer)):
            raise ValueError(f"the lens's focal scale must be a number, got {scale!r}")
        lo, hi = FOCAL_SCALE_RANGE
        if not (math.isfinite(scale) and lo <= scale <= hi):
            raise ValueError(f"the lens's focal scale must be a finite number in [{lo}, {hi}] (a tolerance "
                             f"about the nominal lens), got {scale!r}")
        try:
            offset = tuple(float(c) for c in self.centre_offset_px)
        except (TypeError, ValueError):
            raise ValueError(f"the lens's centre offset must be two numbers (du, dv) in pixels, got "
                             f"{self.centre_offset_px!r}") from None
        if len(offset) != 2 or not all(math.isfinite(c) and abs(c) <= MAX_CENTRE_OFFSET_PX for c in offset):
            raise ValueError(f"the lens's centre offset must be two finite numbers (du, dv) within "
                             f"+-{MAX_CENTRE_OFFSET_PX:g} px, got {self.centre_offset_px!r}")
        object.__setattr__(self, "focal_scale", float(scale))
        object.__setattr__(self, "centre_offset_px", offset)

    @property
    def is_nominal(self) -> bool:
        return self.focal_scale == 1.0 and self.centre_offset_px == (0.0, 0.0)

    @property
    def centre_px(self) -> tuple[float, float]:
        """The true optical centre (col, row)."""
        return geometry.CENTRE_PX + self.centre_offset_px[0], geometry.CENTRE_PX + self.centre_offset_px[1]

    @property
    def rad_per_px(self) -> float:
        """The true lens's radial angle per pixel, rad (the nominal 0.77 deg times focal_scale)."""
        return math.radians(geometry.HALF_FOV_DEG) / geometry.CIRCLE_RADIUS_PX * self.focal_scale

    def off_axis_angle(self, u, v) -> np.ndarray:
        """The true off-axis angle (rad) at pixel positions (col u, row v), fractional ones too."""
        cu, cv = self.centre_px
        r = np.hypot(np.asarray(u, dtype=np.float64) - cu, np.asarray(v, dtype=np.float64) - cv) \
            / geometry.CIRCLE_RADIUS_PX
        return np.deg2rad(self.focal_scale * r * geometry.HALF_FOV_DEG)

    def rays_at(self, u, v) -> np.ndarray:
        """Camera-frame unit rays (..., 3) float64 of the true lens at pixel positions (col u, row v),
        fractional ones too (sub-pixel samples); at the nominal lens and integer positions they are
        geometry.pixel_rays()'s."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        cu, cv = self.centre_px
        du, dv = u - cu, v - cv
        theta = np.deg2rad(self.focal_scale * (np.hypot(du, dv) / geometry.CIRCLE_RADIUS_PX) * geometry.HALF_FOV_DEG)
        psi = np.arctan2(dv, du)
        s = np.sin(theta)
        return np.stack([np.cos(theta), s * np.cos(psi), -s * np.sin(psi)], axis=-1)

    def pixel_rays(self) -> np.ndarray:
        """Unit viewing ray of every pixel through the true lens, (240, 240, 3) float64, camera frame;
        the nominal lens's are exactly geometry.pixel_rays()."""
        if self.is_nominal:
            return geometry.pixel_rays()
        v, u = np.mgrid[0:geometry.IMAGE_SIZE, 0:geometry.IMAGE_SIZE].astype(np.float64)
        return self.rays_at(u, v)

    def lit_mask(self) -> np.ndarray:
        """bool (240, 240): the pixels the true lens lights, inside the nominal image circle
        (geometry.circle_mask) and inside the true field (true off-axis angle <= HALF_FOV_DEG)."""
        inside = geometry.circle_mask()
        if self.is_nominal:
            return inside
        v, u = np.mgrid[0:geometry.IMAGE_SIZE, 0:geometry.IMAGE_SIZE].astype(np.float64)
        return inside & (self.off_axis_angle(u, v) <= math.radians(geometry.HALF_FOV_DEG))

    def describe(self) -> dict:
        return {"focal_scale": self.focal_scale, "centre_offset_px": list(self.centre_offset_px)}


NOMINAL_LENS = Lens()
