"""Worlds with depth for the flight simulator, and their fisheye renderer.

The first releases' camera only turned inside a panorama at infinity (render.FisheyeRenderer).
A flying sensor also translates, a metre or two from walls and the ground, and what it sees then
depends on where it is: near surfaces move faster in the image than far ones (the flow of a
translation is v / D). A `World` is a scene with geometry; `World.renderer(lens)` draws what the
camera sees from a pose (`render_pose(camera_to_ned, position_ned)`, the frames of
sensor_core.trajectory: NED world, camera rays to NED by `VehicleState.camera_to_ned`) through the
true lens (sensor_core.optics), and reports the median depth of what it saw (`median_depth()`, for
the truth's v / D).

Worlds (`make_world(name, scene, seed)`, WORLD_NAMES):

- ``panorama``: today's world, the scene at infinity; its renderer is render.FisheyeRenderer and its
  frames are today's bit for bit.
- ``room``: inside a box ROOM_SIZE_M (north x east x floor to ceiling), floor at z = 0 (NED, down
  positive: the ceiling is at z = -2.8), centred on north = east = 0; walls 1-3 m from the camera.
- ``corridor``: a long closed box CORRIDOR_SIZE_M, flown along its centre line.
- ``field``: outdoors: a ground plane at z = 0 to the horizon, the scene's panorama as the sky at
  infinity above it, and near objects placed from the seed: poles and tree trunks (vertical
  cylinders) and one or two free-standing walls (boxes seen from outside), none nearer than
  FIELD_CLEARANCE_M to the flight volume.

Each world has a `flight_volume` (trajectory.FlightVolume), the box trajectories may fly in;
nothing solid is inside it.

Textures. Every surface is textured from the world's scene, the same generators as the panoramas
A-F, so ``--world room --scene E`` puts E's statistics on the walls. The prefiltered panorama's
equatorial band is made into a tileable planar texture: a surface point with in-surface coordinates
(s, t) in metres (walls: horizontal position along the wall, to the right seen from the camera's
side, and height; floor, ceiling, ground: east and north; cylinders: arc length and height) looks
up longitude lon = s / TEXTURE_RADIUS_M (periodic) and, vertically, a coordinate that folds back
at the band's edges, so the texture tiles without a step. TEXTURE_RADIUS_M = 2 m per radian: a
wall 2 m away shows the scene at about its native angular scale. Each surface has its own seeded
offsets, so the walls differ. Choices beyond the suggested design, and why:

- The vertical coordinate is Mercator's (y = t / TEXTURE_RADIUS_M, lat = atan(sinh y)) rather than
  latitude itself: the mapping is conformal, so the texture on a wall is isotropic (a disc of scene
  B stays round; in the equirectangular band it would be stretched sideways by 1 / cos(lat), 1.4x
  at 45 deg), and the sphere's isotropic prefilter stays isotropic on the surface. Its scale varies
  by 1 / cos(lat) across the band, which is +-TEXTURE_BAND_DEG (41 deg: a tile has half as many
  rows as columns, so a texel is square), where that is 1.32; the level of detail takes it into
  account (below).
- The band is resampled once, at construction, into planar tiles whose rows are uniform in the
  Mercator coordinate, both halves of the fold in one doubly periodic tile: a look-up is a plain
  bilinear fetch, no trigonometry per ray.
- Cylinders fold their arc length too (s = R |alpha|, alpha from a seeded angle): a circumference
  2 pi R is no whole number of texture periods, and a periodic s would leave a step at the back.
- The sky (field) is the panorama looked up by direction at infinity, as FisheyeRenderer does, from
  the same 0.35 deg prefiltered panorama and the same remap.

Anti-aliasing. (a) Textures: a mip pyramid, level L the panorama prefiltered on the sphere by
sigma_L = PREFILTER_SIGMA_DEG * 2**L (render.prefilter_panorama; each level from the previous one by
the Gaussian that adds the missing variance, then halved), each resampled into its tile at half its
own resolution, so that the filter is about one texel (a Gaussian of one texel lets through 0.7 %
at the Nyquist frequency: no aliasing, and the tiles take 4x less memory and cache, 3 MB in all),
down to TEXTURE_MIN_ROWS rows; looked up trilinearly. The level makes the texture's blur on the
surface the panorama renderer's 0.35 deg per 0.77 deg pixel: with the pixel's footprint
focal_scale * 0.77 deg * distance / max(|cos incidence|, COS_INCIDENCE_MIN) metres,
2**L = footprint * cos(lat) / (0.77 deg * TEXTURE_RADIUS_M) (cos(lat): the Mercator scale of the
texel's row). Nearer than about 2 m the level is 0 and the texture is a little blurrier than the
pixels, never aliased. (b) Geometric edges (the creases between surfaces, the silhouettes of
poles, the horizon) by adaptive supersampling: a pixel is drawn again from SUPERSAMPLE**2 sub-pixel
rays through the true lens, averaged, when an edge may cross it. That is found after the pass over
the pixel centres: a pixel whose right, left, upper or lower neighbour shows another surface,
unless its ray is farther than the farthest sub-sample (EDGE_MARGIN x 0.63 px) from every edge it
could be near (the horizon, by the ray's elevation; 0, always near, for the creases, a box's edges
and an object's foot on the ground); and a pixel within that distance of the outline of a cylinder
in front (its sides and the top's rim), whether its ray hits the cylinder or not, so that poles
thinner than a pixel, which may fall between the centres, are not lost, and each silhouette costs
1.3 pixels a row rather than the 2 of the neighbour test. A straight edge crossing a pixel passes
within max(|cos|, |sin|) of a neighbour's centre, so the neighbours see every edge; the surfaces are
planes or convex, none occludes itself. The rays traced for the neighbour test include a ring of
unlit pixels round the lit region, also outside the image: without them an edge leaving through
the rim went unseen there, and its pixels popped as it moved. The sub-pixel offsets are an n-rooks
pattern (all n**2 offsets differ in u and in v; for 3 x 3 one with no three samples on a line,
`_ROOKS_9`), so that a vertical or horizontal edge, the commonest here (creases, poles), crosses
one sample at a time and an edge at any angle at most two: the pixel changes in steps of 1/9 of the
edge's contrast (2/9 at worst), where a regular 3 x 3 grid steps by 1/3. The sub-rays are the
pixel's ray plus the lens's derivatives times the offset (precomputed per pixel; the second-order
error is 1e-3 px), and they look the textures up with a footprint `sub_footprint(n)` times the
pixel's, so that the texture blur plus the spread of the samples has the variance of an ordinary
pixel's: the edge pixels look neither sharper nor blurrier than their neighbours.

Speed. A frame is a few numba passes and cv2.remap calls. `_trace_look` takes the traced pixels'
rays BLOCK_RAYS at a time through loops over structure-of-arrays buffers that stay in the cache:
the rotation, the enclosure or the ground and the look-up coordinates have no data-dependent
control flow and compile to 8-lane vector code; the field's objects are tested per ray, scalar.
It writes each ray's two look-ups (the two mip levels, or the sky and a fixed texel) as
coordinates in one texture atlas (the sky and all the tiles, each with a border of one texel
copied from the opposite edge, so a bilinear fetch never wraps), whose level offsets follow from
the level arithmetically (no table look-up, which would stop the vector code). cv2.remap fetches
them (SIMD bilinear, 1.6 ns a look-up, against 5 ns for a scalar numba loop: LLVM does not
vectorise gathers for this processor), and `_frame_finish` blends the two levels into the image,
row by row (a row's lit pixels are contiguous), and finds the edge pixels, whose sub-rays go the
same way (without the outline distances, which only the centres need). One long scalar loop doing
everything per ray, the first version, took 10x as long: it spilled its registers, kept one cache
miss in flight at a time, and numba's reference counting around inlined helpers that take arrays,
which its pruning does not remove across their branches, cost as much again. Nothing is allocated
per frame but the output image. The field culls its objects per ray: once a frame, each object's
interval of azimuth seen from the camera goes into AZIMUTH_BINS bins, nearest object first, with
the steepest slope up to a top in the bin (`_cull`); a ray tests only the objects of its azimuth's
bin, none if it climbs above their tops, and stops at the first whose nearest point is farther
than its hit so far. That is exact for vertical cylinders and for boxes, whatever the ray's
elevation: a ray hits them only if its horizontal direction does.

Depth. `median_depth()` is the median distance (metres along the ray) of the surfaces the
pixel-centre rays hit over the lit image circle of the last render: the sky, at infinity, moves
nothing when the camera translates and is left out (inf when nothing else is seen), so that v/D is
the translational flow where there is any. It is estimated from every
DEPTH_STRIDE-th lit pixel in raster order (about 4,100 of 45,244: a regular lattice over the image,
within a fraction of a per cent of the full median for these smooth depth maps) by a selection in
place, about 20 us; computed when asked and kept until the next render.

Determinism: a world is built from (name, scene, seed) alone (the scene from make_scene, the
geometry and the texture offsets from a generator seeded by the seed and the world's name), and
rendering involves no randomness.
"""

from __future__ import annotations

import copy
import math
import zlib
from abc import ABC, abstractmethod

import cv2
import numpy as np
from numba import njit

from . import geometry
from .optics import NOMINAL_LENS, Lens
from .render import _POLE_PAD, PREFILTER_SIGMA_DEG, FisheyeRenderer, _atan2, _pole_extension, prefilter_panorama
from .scenes import CONTROLS, SCENE_NAMES, Scene, make_scene
from .trajectory import UNBOUNDED, FlightVolume

WORLD_NAMES = ("panorama", "room", "corridor", "field")
#: scene names a world accepts (the panoramas' generators)
WORLD_SCENES = SCENE_NAMES + tuple(CONTROLS)

TEXTURE_RADIUS_M = 2.0            # metres of surface per radian of panorama
TEXTURE_BAND_MERCATOR = math.pi / 4   # half-height of the band in Mercator units (a tile: rows = columns / 2)
TEXTURE_BAND_DEG = math.degrees(math.atan(math.sinh(TEXTURE_BAND_MERCATOR)))   # 40.9 deg
TEXTURE_MIN_ROWS = 4              # the coarsest mip level's rows (sigma 45 deg: about the mean grey)
TEXTURE_MAX_LEVELS = 16           # the level arithmetic's range (a 1024-row panorama has 8)
COS_INCIDENCE_MIN = 1.0 / 64.0    # grazing incidence: the footprint stops growing (the pyramid ends first)
SUPERSAMPLE = 3                   # n: edge pixels are drawn from n x n sub-pixel rays
AZIMUTH_BINS = 256                # the field's culling bins (1.4 deg each)
DEPTH_STRIDE = 11                 # median_depth samples every 11th lit pixel
BLOCK_RAYS = 2048                 # rays traced together: the stages' buffers (150 kB) stay in the cache
SUB_RAYS_MAX = 30000              # sub-rays traced together (a remap row: < 32767)
EDGE_MARGIN = 1.1                 # an edge nearer a pixel's ray than this x its farthest sub-sample is supersampled

#: the panorama renderer's ratio of prefilter to pixel: what the texture levels reproduce on surfaces
_NOMINAL_RAD_PER_PX = math.radians(geometry.HALF_FOV_DEG) / geometry.CIRCLE_RADIUS_PX
_BLUR_RATIO = PREFILTER_SIGMA_DEG / (geometry.HALF_FOV_DEG / geometry.CIRCLE_RADIUS_PX)
_MAX_MAP_COLS = 32000             # cv2.remap needs map sides < SHRT_MAX

ROOM_SIZE_M = (5.0, 4.0, 2.8)          # north, east, floor to ceiling
ROOM_VOLUME = FlightVolume((0.0, 0.0, -1.3), (1.2, 0.9, 0.35))
CORRIDOR_SIZE_M = (30.0, 2.0, 2.6)
CORRIDOR_VOLUME = FlightVolume((0.0, 0.0, -1.3), (12.0, 0.3, 0.3))
FIELD_VOLUME = FlightVolume((0.0, 0.0, -1.5), (6.0, 3.0, 0.8))
FIELD_CLEARANCE_M = 1.5           # no object nearer the flight volume than this
FIELD_REACH_M = 9.0               # objects stand within this of the flight volume (horizontally)
FIELD_POLES = 6                   # radius 0.05-0.1 m, 3-8 m tall (more cost 10 % a frame per 4 objects)
FIELD_TREES = 8                   # trunks of radius 0.15-0.35 m, 4-10 m tall
FIELD_MIN_WIDTH_PX = 0.5          # every object at least this wide from anywhere in the flight volume

# surface ids: the enclosure's faces, the ground, the sky, then the objects' surfaces
_NORTH, _SOUTH, _EAST, _WEST, _FLOOR, _CEILING, _GROUND, _SKY = range(8)
_FIRST_OBJECT = 8
_BOX_FACES = 5                    # +x, -x, +y, -y (local), top

# fastmath without nnan / ninf: the tracer relies on inf for "no hit yet" and the sky's distance
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}
_TWO_PI = 2.0 * math.pi
_INV_PERIOD_S = 1.0 / (_TWO_PI * TEXTURE_RADIUS_M)     # the texture's period along s: 12.6 m
_INV_PERIOD_T = 1.0 / (math.pi * TEXTURE_RADIUS_M)     # along t (both halves of the fold): 6.3 m
_BELOW_ONE = 1.0 - 2.0 ** -30      # u, v < 1 (u - floor(u) may round to 1)
_B = TEXTURE_BAND_MERCATOR
# log2(1 + f) ~ f (c1 + f (c2 + f c3)) on [0, 1], exact at both ends (c1 + c2 + c3 = 1), within 9e-4
_LOG2_C1, _LOG2_C2 = 1.4228636702793511, -0.5820812447116932
_LOG2_C3 = 1.0 - _LOG2_C1 - _LOG2_C2
# sech(y) for |y| <= B as a polynomial in y^2 (to 3e-6): the Mercator scale cos(lat) of a texel row
_SECH0, _SECH1, _SECH2, _SECH3, _SECH4 = (0.9999990682390841, -0.499914819325484, 0.2070909808867405,
                                          -0.07828680371724422, 0.0199788268514659)


#: the 9 sub-pixel samples for n = 3: strata (i, _ROOKS_9[i]) of a 9 x 9 grid, an n-rooks pattern
#: (every sample in its own column and row) with no three samples on a line and at least sqrt(5)
#: strata apart (searched over all 9! arrangements with the centre at the centre): an edge at any
#: angle crosses at most two samples at once, where the rotated 3 x 3 grid lines up three
_ROOKS_9 = (0, 2, 5, 7, 4, 8, 1, 3, 6)


def _sub_offsets(n: int) -> np.ndarray:
    """(n*n, 2) sub-pixel offsets (du, dv), the centre (for odd n) first: an n-rooks pattern, every
    offset distinct in u and in v at the centres of n**2 strata of the pixel; _ROOKS_9 for n = 3,
    else the rotated grid ((n i + j), (n j - i)) / n**2, i, j centred on 0."""
    if n < 1:
        raise ValueError(f"supersampling takes n >= 1 sub-rays a side, got {n!r}")
    if n == 3:
        k = np.arange(9)
        offsets = np.stack([(k - 4) / 9.0, (np.array(_ROOKS_9) - 4) / 9.0], axis=-1)
    else:
        c = (n - 1) / 2.0
        idx = np.arange(n) - c
        i, j = np.meshgrid(idx, idx, indexing="ij")
        offsets = np.stack([(n * i + j).ravel(), (n * j - i).ravel()], axis=-1) / (n * n)
    order = np.argsort(np.hypot(offsets[:, 0], offsets[:, 1]), kind="stable")
    return np.ascontiguousarray(offsets[order])


def sub_footprint(n: int, spread_px2: float | None = None) -> float:
    """The footprint of a sub-sample's texture look-up relative to the pixel's, for n x n samples:
    the texture blur (sigma = _BLUR_RATIO pixels times this) plus the spread of the samples in u or
    v (variance spread_px2; an n-rooks pattern's (n**4 - 1) / (12 n**4) px^2 by default) add up to the
    variance of a pixel-centre look-up."""
    if n <= 1:
        return 1.0
    spread = (n ** 4 - 1) / (12.0 * n ** 4) if spread_px2 is None else spread_px2
    return math.sqrt(max(_BLUR_RATIO ** 2 - spread, 0.25 * _BLUR_RATIO ** 2)) / _BLUR_RATIO


# --------------------------------------------------------------------------------------------
# Textures


class Textures:
    """The read-only texture data of a world, built once from its scene: the atlas (float32) of
    the mip pyramid's tiles and, for a world with a sky, the sky (the 0.35 deg prefiltered
    panorama with one row beyond each pole, as FisheyeRenderer has it), each with a border of one
    texel copied from its opposite edge.

    Layout: the sky (if any) at the top left; below it level 0's tile, and to its right the other
    levels one below the other, so that level L >= 1 starts at column X1 = W0 + 2 and row
    Y0 + H0 (1 - 2**(1 - L)) + 2 (L - 1). ``amap`` = (X0, Y0, W0, H0, X1, last level, sky column,
    sky row) of the tiles' corners and sizes without borders."""

    def __init__(self, scene: Scene, with_sky: bool):
        pano = scene.panorama
        rows = pano.shape[0]
        if rows & (rows - 1):
            # the pyramid halves the panorama down to TEXTURE_MIN_ROWS: resample to a power of two
            # first (up, keeping the detail), or an odd height would cut it short
            rows = 1 << int(math.ceil(math.log2(rows)))
            pano = np.clip(cv2.resize(np.asarray(pano, np.float32), (2 * rows, rows), interpolation=cv2.INTER_LINEAR),
                           0.0, 1.0)
        level = prefilter_panorama(pano, PREFILTER_SIGMA_DEG)
        height, width = level.shape
        self.sky_frame = np.ascontiguousarray(scene.frame, dtype=np.float64)
        # the map of render.FisheyeRenderer: col = lon W / 2 pi + W/2 - 1/2, row = -lat H / pi + H/2 - 1/2 + pad
        self.sky_map = np.array([width / _TWO_PI, width / 2.0 - 0.5, -height / math.pi, height / 2.0 - 0.5 + _POLE_PAD])
        sky = None
        if with_sky:
            top, bottom = _pole_extension(level, _POLE_PAD)
            sky = np.pad(np.vstack([top, level, bottom]), ((0, 0), (1, 1)), mode="wrap")
        tiles, sigmas = [], []
        sigma = PREFILTER_SIGMA_DEG
        while True:
            # level L's tile: the panorama blurred by sigma_L (2 of its rows), at half its resolution
            rows = level.shape[0]
            if rows % 2 or rows // 2 < TEXTURE_MIN_ROWS:
                break
            tiles.append(np.pad(_mercator_tile(_halve(level)), 1, mode="wrap"))
            sigmas.append(sigma)
            if len(tiles) == TEXTURE_MAX_LEVELS:
                break
            # the next level: blur by what sigma_{L+1}^2 - sigma_L^2 adds (on the sphere), then halve
            level = _halve(prefilter_panorama(level, sigma * math.sqrt(3.0)))
            sigma *= 2.0
        if not tiles:
            raise ValueError(f"a world needs a panorama of at least {2 * TEXTURE_MIN_ROWS} rows, got {height}")
        self.sigmas_deg = tuple(sigmas)
        h0, w0 = tiles[0].shape[0] - 2, tiles[0].shape[1] - 2
        y0 = 0 if sky is None else sky.shape[0]
        x1 = w0 + 2
        corners = [(0, y0)]
        for lvl in range(1, len(tiles)):
            corners.append((x1, y0 + sum(t.shape[0] for t in tiles[1:lvl])))
        rows = max(c[1] + t.shape[0] for t, c in zip(tiles, corners))
        cols = max([c[0] + t.shape[1] for t, c in zip(tiles, corners)] + ([sky.shape[1]] if sky is not None else []))
        atlas = np.zeros((rows, cols), np.float32)
        if sky is not None:
            atlas[:sky.shape[0], :sky.shape[1]] = sky
        for t, (cx, cy) in zip(tiles, corners):
            atlas[cy:cy + t.shape[0], cx:cx + t.shape[1]] = t
        for lvl, (cx, cy) in enumerate(corners[1:], start=1):     # the arithmetic of `_look`
            assert cy == y0 + h0 * (1 - 2.0 ** (1 - lvl)) + 2 * (lvl - 1) and cx == x1
        self.atlas = atlas
        self.corners = tuple(corners)
        self.amap = np.array([0.0, y0, w0, h0, x1, len(tiles) - 1, 0.0, 0.0])
        self.has_sky = sky is not None
        for a in (self.atlas, self.sky_frame, self.sky_map, self.amap):
            a.flags.writeable = False

    @property
    def n_levels(self) -> int:
        return len(self.corners)

    @property
    def nbytes(self) -> int:
        return self.atlas.nbytes

    def tile(self, level: int) -> np.ndarray:
        """Level ``level``'s tile (rows, cols) without its border, a view (for inspection and tests)."""
        cx, cy = self.corners[level]
        h, w = int(self.amap[3]) >> level, int(self.amap[2]) >> level
        return self.atlas[cy + 1:cy + 1 + h, cx + 1:cx + 1 + w]

    def sky(self) -> np.ndarray:
        """The sky's panorama (H, 2H) without its borders, a view (None without a sky)."""
        if not self.has_sky:
            return None
        width = int(round(self.sky_map[0] * _TWO_PI))
        return self.atlas[_POLE_PAD:int(self.amap[1]) - _POLE_PAD, 1:1 + width]


def _halve(pano: np.ndarray) -> np.ndarray:
    """A panorama at half its resolution: the means of 2x2 blocks (centred on the new pixel centres,
    the same as bilinear sampling there)."""
    return 0.25 * (pano[0::2, 0::2] + pano[1::2, 0::2] + pano[0::2, 1::2] + pano[1::2, 1::2])


def _fold(y: np.ndarray) -> np.ndarray:
    """The Mercator coordinate folded into the band [-B, B], B = TEXTURE_BAND_MERCATOR: a triangle
    wave of period 4B (the texture mirrors at the band's edges)."""
    b = TEXTURE_BAND_MERCATOR
    y = np.mod(np.asarray(y, dtype=np.float64) + b, 4 * b) - b      # [-B, 3B)
    return np.where(y > b, 2 * b - y, y)


def _mercator_tile(pano: np.ndarray) -> np.ndarray:
    """A planar tile (H/2, H) of a prefiltered panorama (H/2, H) (the level's panorama halved): the
    columns are the panorama's (longitude), row j holds the Mercator coordinate B - (j + 1/2) 2 pi / H
    folded into the band (the first half of the rows goes down from +B to -B, the rest back up:
    doubly periodic), resampled linearly between the panorama's rows. A texel is 2 pi / H square
    (Mercator units, at the equator)."""
    rows = pano.shape[0]
    y = _fold(TEXTURE_BAND_MERCATOR - (np.arange(rows) + 0.5) * math.pi / rows)
    lat = np.arctan(np.sinh(y))
    row = (math.pi / 2 - lat) / math.pi * rows - 0.5
    r0 = np.floor(row).astype(np.intp)
    f = (row - r0).astype(np.float32)[:, None]
    tile = pano[r0] * (1.0 - f) + pano[r0 + 1] * f
    return np.ascontiguousarray(np.clip(tile, 0.0, 1.0), dtype=np.float32)


# --------------------------------------------------------------------------------------------
# The numba kernels (module docstring, "Speed")


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _trace_block(rxs, rys, rzs, n, m, p, px_rad, edge_limit, opts, enc, surf, objf, bins, counts, tmax,
                 dxs, dys, dzs, dist, ss, tt, cosi, sids, miss, ray_bin, ray_slope, edge_px, ray_dh, ray_inv_dh,
                 ray_inv_a):
    """The nearest surface of the n camera-frame unit rays (rxs, rys, rzs) of a camera at p
    (NED) turned by m (camera to NED), into the block buffers [0, n): the NED ray, its distance
    (inf: the sky), the surface's id, (s, t) plus the surface's texture offsets, |cos incidence|;
    miss = 1 if the outline of a cylinder in front passes within edge_limit pixels (of px_rad) of
    the ray, whether it hits or misses the cylinder; edge_px, the distance in pixels from the ray
    to the nearest other edge it may be near: the horizon, 0 for those not worked out (an
    enclosure's creases, a box's edges, the foot of an object on the ground); -1 where miss = 1.
    ray_bin .. ray_inv_a: scratch (the ray's azimuth bin, its upward slope, its horizontal length,
    its inverse and the inverse of its square, for the objects)."""
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    px, py, pz = p[0], p[1], p[2]
    inv_px = 1.0 / px_rad
    limit_rad = edge_limit * px_rad
    # the fixed surfaces' texture offsets
    sn, tn, s_s, t_s = surf[_NORTH, 0], surf[_NORTH, 1], surf[_SOUTH, 0], surf[_SOUTH, 1]
    se, te, sw, tw = surf[_EAST, 0], surf[_EAST, 1], surf[_WEST, 0], surf[_WEST, 1]
    sf, tf, sc, tc = surf[_FLOOR, 0], surf[_FLOOR, 1], surf[_CEILING, 0], surf[_CEILING, 1]
    sg, tg = surf[_GROUND, 0], surf[_GROUND, 1]
    if opts[0]:
        # inside the enclosure: the nearest of the three exit planes. s runs to the right seen from
        # inside, t up on the walls; on the floor s east, t north, on the ceiling s east, t south.
        xmin, xmax, ymin, ymax, zmin, zmax = enc[0], enc[1], enc[2], enc[3], enc[4], enc[5]
        for k in range(n):
            rx, ry, rz = rxs[k], rys[k], rzs[k]
            x = m00 * rx + m01 * ry + m02 * rz
            y = m10 * rx + m11 * ry + m12 * rz
            z = m20 * rx + m21 * ry + m22 * rz
            dxs[k] = x
            dys[k] = y
            dzs[k] = z
            tx = ((xmax if x > 0.0 else xmin) - px) / x
            ty = ((ymax if y > 0.0 else ymin) - py) / y
            tz = ((zmax if z > 0.0 else zmin) - pz) / z
            tx = tx if x != 0.0 else np.inf
            ty = ty if y != 0.0 else np.inf
            tz = tz if z != 0.0 else np.inf
            t = min(tx, min(ty, tz))
            isx = t == tx
            isy = (t == ty) & (t != tx)
            qx = px + t * x
            qy = py + t * y
            qz = pz + t * z
            fx = _NORTH if x > 0.0 else _SOUTH
            fy = _EAST if y > 0.0 else _WEST
            fz = _FLOOR if z > 0.0 else _CEILING
            s_wall_x = (qy + sn) if x > 0.0 else (s_s - qy)
            s_wall_y = (se - qx) if y > 0.0 else (qx + sw)
            s_flat = qy + (sf if z > 0.0 else sc)
            t_flat = (qx + tf) if z > 0.0 else (tc - qx)
            t_wall_x = tn if x > 0.0 else t_s
            t_wall_y = te if y > 0.0 else tw
            dist[k] = t
            sids[k] = fx if isx else (fy if isy else fz)
            ss[k] = s_wall_x if isx else (s_wall_y if isy else s_flat)
            tt[k] = (t_wall_x - qz) if isx else ((t_wall_y - qz) if isy else t_flat)
            cosi[k] = abs(x) if isx else (abs(y) if isy else abs(z))
            miss[k] = 0
            edge_px[k] = 0.0
    else:
        # the ground plane z = 0 below, the sky above (s east, t north on the ground); and for the
        # objects' culling each ray's azimuth bin and its slope upwards (tan elevation)
        has_ground = opts[1] != 0
        n_bins = counts.size
        bin_scale = n_bins / _TWO_PI
        for k in range(n):
            rx, ry, rz = rxs[k], rys[k], rzs[k]
            x = m00 * rx + m01 * ry + m02 * rz
            y = m10 * rx + m11 * ry + m12 * rz
            z = m20 * rx + m21 * ry + m22 * rz
            dxs[k] = x
            dys[k] = y
            dzs[k] = z
            hit = has_ground & (z > 0.0)
            t = -pz / z if hit else np.inf
            dist[k] = t
            sids[k] = _GROUND if hit else _SKY
            ss[k] = (py + t * y + sg) if hit else 0.0
            tt[k] = (px + t * x + tg) if hit else 0.0
            cosi[k] = z if hit else 1.0
            miss[k] = 0
            horizontal = math.sqrt(x * x + y * y)
            ray_bin[k] = min(max(int((_atan2(y, x) + math.pi) * bin_scale), 0), n_bins - 1)
            ray_slope[k] = -z / horizontal if horizontal > 1e-12 else np.inf

            edge_px[k] = abs(z) * inv_px                  # the horizon: |elevation| >= |z|
    n_cyl = opts[2]
    if n_cyl + opts[3] == 0:
        return
    # for the objects' scalar loop, worked out before it in vector code (a loop of its own: with more
    # outputs the ground's loop no longer vectorised): in the scalar loop the chain of square roots
    # and divisions per ray, 13 cycles of latency each, set the pace
    for k in range(n):
        x, y = dxs[k], dys[k]
        a = x * x + y * y
        horizontal = math.sqrt(a)
        ray_dh[k] = horizontal
        ray_inv_dh[k] = 1.0 / horizontal if horizontal > 1e-12 else 0.0
        ray_inv_a[k] = 1.0 / a if a > 1e-24 else 0.0
    # the objects, per ray: those of its azimuth's bin, nearest first (_cull), unless the ray climbs
    # above all their tops (tmax: the bin's steepest slope to a top; the near-miss margin's slope
    # too). What depends on the camera alone comes from _cull's table objf; the nearest hit's
    # texture coordinates are worked out once, after the loop.
    for k in range(n):
        b = ray_bin[k]
        if counts[b] == 0:
            continue
        inv_a = ray_inv_a[k]
        if inv_a == 0.0:
            continue
        if ray_slope[k] > tmax[b] + 2.0 * limit_rad * ray_inv_dh[k]:
            continue
        dx, dy, dz = dxs[k], dys[k], dzs[k]
        a = dx * dx + dy * dy
        dh = ray_dh[k]
        best = dist[k]
        hit = -1
        face = 0
        edge = edge_px[k]
        outline = np.inf                                      # px to the nearest cylinder's outline
        beyond = -1
        for q in range(counts[b]):
            j = bins[b, q]
            if best * dh < objf[j, 0]:        # this and every later object is beyond the hit
                beyond = j
                break
            if j < n_cyl:
                ox, oy, c, r, zt = objf[j, 1], objf[j, 2], objf[j, 3], objf[j, 4], objf[j, 5]
                bb = ox * dx + oy * dy
                disc = bb * bb - a * c
                tc = -bb * inv_a                              # the closest approach to the axis
                if limit_rad > 0.0 and 0.0 < tc < best:
                    # its outline seen along the ray: the sides (the horizontal gap from the ray to
                    # the radius, negative inside) below the top, the top's rim (the height gap,
                    # foreshortened by the ray's elevation) above it. Worked out only if it may be
                    # within the limit: side (d_perp + r) = -disc / a, so |side| < lim needs
                    # |disc| < a lim (2 r + lim); the rim, a ray inside (disc >= 0) near the top.
                    lim = limit_rad * tc
                    below = (pz + tc * dz - zt) * dh           # > 0: beside the body
                    if abs(disc) < a * lim * (2.0 * r + lim) or (disc >= 0.0 and abs(below) < lim):
                        side = math.sqrt(max((c + r * r) - bb * bb * inv_a, 0.0)) - r
                        if below >= 0.0:
                            gap = side if side > 0.0 else min(-side, below)
                        else:
                            gap = math.sqrt(max(side, 0.0) ** 2 + below * below)
                        outline = min(outline, gap / tc * inv_px)
                # the side, by selects rather than branches: near the silhouettes, where the
                # sub-rays are, hit and miss alternate and a branch mispredicted half the time
                th = (-bb - math.sqrt(max(disc, 0.0))) * inv_a
                side_hit = (disc >= 0.0) & (th > 0.0) & (th < best) & (pz + th * dz >= zt)
                best = th if side_hit else best
                hit = j if side_hit else hit
                face = 0 if side_hit else face
                if pz < zt and dz > 0.0 and disc >= 0.0:      # from above the top: its cap
                    th = (zt - pz) / dz
                    hx = ox + th * dx
                    hy = oy + th * dy
                    if 0.0 < th < best and hx * hx + hy * hy <= r * r:
                        best, hit, face = th, j, 1
            else:
                edge = 0.0                                    # a box's edges: by the neighbours
                lx, ly, cs, sn_ = objf[j, 1], objf[j, 2], objf[j, 3], objf[j, 4]
                hxb, hyb, zt = objf[j, 5], objf[j, 6], objf[j, 7]
                ldx = cs * dx + sn_ * dy
                ldy = -sn_ * dx + cs * dy
                t_in = -np.inf
                t_out = np.inf
                f = 0
                if ldx != 0.0:
                    t1 = (-hxb - lx) / ldx
                    t2 = (hxb - lx) / ldx
                    if ldx > 0.0:
                        t_in, t_out, f = t1, t2, 1             # enters through -x
                    else:
                        t_in, t_out, f = t2, t1, 0             # through +x
                elif abs(lx) > hxb:
                    continue
                if ldy != 0.0:
                    t1 = (-hyb - ly) / ldy
                    t2 = (hyb - ly) / ldy
                    if ldy > 0.0:
                        if t1 > t_in:
                            t_in, f = t1, 3
                        t_out = min(t_out, t2)
                    else:
                        if t2 > t_in:
                            t_in, f = t2, 2
                        t_out = min(t_out, t1)
                elif abs(ly) > hyb:
                    continue
                if dz > 0.0:
                    t1 = (zt - pz) / dz
                    if t1 > t_in:
                        t_in, f = t1, 4
                    t_out = min(t_out, -pz / dz)
                elif dz < 0.0:
                    t_out = min(t_out, (zt - pz) / dz)
                    t_in = max(t_in, -pz / dz)
                elif pz < zt:
                    continue
                if t_in <= t_out and t_in > 0.0 and t_in < best:
                    best, hit, face = t_in, j, f
        if beyond >= 0 and hit < 0 and sids[k] == _GROUND:
            # the ray meets the ground before an object: the object's foot is an edge as near as
            # the elevations of the two points, h / distance, differ
            height = -pz
            if height * (1.0 / (best * dh) - 1.0 / max(objf[beyond, 0], 1e-9)) * inv_px < 1.0:
                edge = 0.0
        if outline < edge_limit:                      # a cylinder's outline crosses the pixel
            miss[k] = 1
            edge = -1.0
        edge_px[k] = edge
        if hit < 0:
            continue
        z = pz + best * dz
        if hit < n_cyl:
            ox, oy, r = objf[hit, 1], objf[hit, 2], objf[hit, 4]
            if face == 0:                                      # the side
                hx = ox + best * dx
                hy = oy + best * dy
                alpha = _atan2(hy, hx) - objf[hit, 6]
                if alpha > math.pi:
                    alpha -= _TWO_PI
                elif alpha < -math.pi:
                    alpha += _TWO_PI
                sid = _FIRST_OBJECT + hit
                s, tv, ci = r * abs(alpha), -z, abs(dx * hx + dy * hy) * objf[hit, 7]    # s folded: no step at the back
            else:                                              # the cap
                sid = _FIRST_OBJECT + n_cyl + hit
                s, tv, ci = py + best * dy, px + best * dx, dz
        else:
            jb = hit - n_cyl
            lx, ly, cs, sn_ = objf[hit, 1], objf[hit, 2], objf[hit, 3], objf[hit, 4]
            ldx = cs * dx + sn_ * dy
            ldy = -sn_ * dx + cs * dy
            qlx = lx + best * ldx
            qly = ly + best * ldy
            sid = _FIRST_OBJECT + 2 * n_cyl + _BOX_FACES * jb + face
            if face == 0:                                      # s to the right seen from outside
                s, tv, ci = -qly, -z, abs(ldx)
            elif face == 1:
                s, tv, ci = qly, -z, abs(ldx)
            elif face == 2:
                s, tv, ci = qlx, -z, abs(ldy)
            elif face == 3:
                s, tv, ci = -qlx, -z, abs(ldy)
            else:
                s, tv, ci = qly, qlx, abs(dz)
        dist[k] = best
        sids[k] = sid
        ss[k] = s + surf[sid, 0]
        tt[k] = tv + surf[sid, 1]
        cosi[k] = ci


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _look_block(n, kfoot, amap, has_sky, sky_frame, sky_map, dxs, dys, dzs, dist, ss, tt, cosi, sids,
                ax, ay, bx, by, fr):
    """The atlas coordinates of the two look-ups of the n traced rays of a block, into ax, ay (the
    finer mip level), bx, by (the next) and fr (the weight of the second). A surface's
    texture is at u = s / period_s, v = -t / period_t, both in [0, 1), and at the level
    log2(footprint in level-0 filter widths) clamped to [0, last]; kfoot is the pixel footprint per
    metre of distance over TEXTURE_RADIUS_M (focal_scale * footprint factor / TEXTURE_RADIUS_M).
    The level: whole octaves by comparisons and a cubic in the rest exact at both ends (continuous,
    to 1e-3); the Mercator scale cos(lat) = sech(y) of the texel row y by a polynomial; each
    level's corner in the atlas by the layout's arithmetic (Textures). The sky: its panorama column
    and row, and a fixed texel with weight 0."""
    x0_, y0_, w0, h0, x1_, last, sky_x, sky_y = amap[0], amap[1], amap[2], amap[3], amap[4], amap[5], amap[6], amap[7]
    top = 2.0 ** last
    f00, f01, f02 = sky_frame[0, 0], sky_frame[0, 1], sky_frame[0, 2]
    f10, f11, f12 = sky_frame[1, 0], sky_frame[1, 1], sky_frame[1, 2]
    f20, f21, f22 = sky_frame[2, 0], sky_frame[2, 1], sky_frame[2, 2]
    col_scale, col_offset, row_scale, row_offset = sky_map[0], sky_map[1], sky_map[2], sky_map[3]
    for k in range(n):
        u = ss[k] * _INV_PERIOD_S
        u -= math.floor(u)
        u = min(u, _BELOW_ONE)
        v = -tt[k] * _INV_PERIOD_T
        v -= math.floor(v)
        v = min(v, _BELOW_ONE)
        y = _B - 4.0 * _B * v                          # the row's Mercator coordinate, folded into the band
        y = (-2.0 * _B - y) if y < -_B else y
        y2 = y * y
        coslat = _SECH0 + y2 * (_SECH1 + y2 * (_SECH2 + y2 * (_SECH3 + y2 * _SECH4)))
        x = dist[k] * coslat * kfoot / max(cosi[k], COS_INCIDENCE_MIN)
        x = min(max(x, 1.0), top)
        octave = 0.0
        scale = 1.0
        if x >= 256.0:
            octave += 8.0
            scale *= 1.0 / 256.0
        if x * scale >= 16.0:
            octave += 4.0
            scale *= 1.0 / 16.0
        if x * scale >= 4.0:
            octave += 2.0
            scale *= 0.25
        if x * scale >= 2.0:
            octave += 1.0
            scale *= 0.5
        f = x * scale - 1.0
        frac = f * (_LOG2_C1 + f * (_LOG2_C2 + f * _LOG2_C3))
        # level a = octave, level b = the next one (the last: itself, with weight 0)
        ob = min(octave + 1.0, last)
        sb = scale * 0.5 if octave < last else scale
        xa = (x0_ if octave == 0.0 else x1_) + 0.5 + u * (w0 * scale)      # + 1 texel of border - 1/2
        ya = (y0_ if octave == 0.0 else y0_ + h0 - 2.0 * h0 * scale + 2.0 * (octave - 1.0)) + 0.5 + v * (h0 * scale)
        xb = (x0_ if ob == 0.0 else x1_) + 0.5 + u * (w0 * sb)
        yb = (y0_ if ob == 0.0 else y0_ + h0 - 2.0 * h0 * sb + 2.0 * (ob - 1.0)) + 0.5 + v * (h0 * sb)
        if has_sky:
            # the panorama at infinity, as FisheyeRenderer looks it up; its world is (north, east, up)
            wx, wy, wz = dxs[k], dys[k], -dzs[k]
            px_ = f00 * wx + f01 * wy + f02 * wz
            py_ = f10 * wx + f11 * wy + f12 * wz
            pz_ = f20 * wx + f21 * wy + f22 * wz
            col = sky_x + 1.0 + _atan2(py_, px_) * col_scale + col_offset          # + its border column
            row = sky_y + _atan2(pz_, math.sqrt(px_ * px_ + py_ * py_)) * row_scale + row_offset
            sky = sids[k] == _SKY
            xa = col if sky else xa
            ya = row if sky else ya
            xb = 1.5 if sky else xb                      # (weight 0: one texel, always in the cache)
            yb = 1.5 if sky else yb
            frac = 0.0 if sky else frac
        ax[k] = xa
        ay[k] = ya
        bx[k] = xb
        by[k] = yb
        fr[k] = frac


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _trace_look(rays, k0, n, m, p, kfoot, px_rad, edge_limit, opts, enc, surf, objf, bins, counts, tmax,
                amap, sky_frame, sky_map, dxs, dys, dzs, dist, ss, tt, cosi, bsids, bmiss, ray_bin, ray_slope,
                bedge, ray_dh, ray_inv_dh, ray_inv_a, ax, ay, bx, by, fr, sids, dists, misses, edges):
    """rays[:, k0:k0 + n], BLOCK_RAYS at a time through _trace_block and _look_block (the block
    buffers dxs .. bedge), into the look-ups ax .. fr and each ray's surface id, distance, near-miss
    flag and edge distance, at [0, n). (The blocks go to the stages as views, indexed from 0: a loop
    writing at an offset, o0 + k, did not vectorise, 3x slower.)"""
    block = dxs.size
    has_sky = opts[1] != 0
    for b0 in range(0, n, block):
        nb = min(block, n - b0)
        r0 = k0 + b0
        _trace_block(rays[0, r0:r0 + nb], rays[1, r0:r0 + nb], rays[2, r0:r0 + nb], nb, m, p, px_rad, edge_limit, opts,
                     enc, surf, objf, bins, counts, tmax, dxs, dys, dzs, dist, ss, tt, cosi, bsids, bmiss,
                     ray_bin, ray_slope, bedge, ray_dh, ray_inv_dh, ray_inv_a)
        e0 = b0 + nb
        _look_block(nb, kfoot, amap, has_sky, sky_frame, sky_map, dxs, dys, dzs, dist, ss, tt, cosi, bsids,
                    ax[b0:e0], ay[b0:e0], bx[b0:e0], by[b0:e0], fr[b0:e0])
        sids[b0:e0] = bsids[:nb]
        dists[b0:e0] = dist[:nb]
        misses[b0:e0] = bmiss[:nb]
        edges[b0:e0] = bedge[:nb]


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _blend(a, b, f, out):
    """out = a + f (b - a): the trilinear look-up's two levels."""
    for i in range(out.size):
        out[i] = a[i] + f[i] * (b[i] - a[i])


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _flag_map(centre, left, right, up, down, lit, edge_px, edge_limit, flag):
    """flag = 1 where a lit pixel is to be supersampled: a 4-neighbour on another surface (the
    surface ids centre, left .. down; -1 where not traced) with an edge within edge_limit of its ray
    (edge_px), or a cylinder's outline that near (edge_px < 0). Images with a border, as views."""
    for i in range(flag.size):
        c = centre[i]
        lf, rt, up_, dn = left[i], right[i], up[i], down[i]
        differs = (((lf != c) & (lf >= 0)) | ((rt != c) & (rt >= 0)) | ((up_ != c) & (up_ >= 0))
                   | ((dn != c) & (dn >= 0)))
        e = edge_px[i]
        flag[i] = lit[i] & ((differs & (e < edge_limit)) | (e < 0.0))


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _frame_finish(va, vb, fr, sids, edges, edge_limit, spans, litp, trace_of, out, idp, eimg, flag, flag_words,
                  flagged):
    """The frame from the traced rays' look-ups (va, vb: the two levels, fr: the second's weight),
    row by row (spans: each image row's first traced ray, first traced pixel in the images with a
    border, traced count, and first lit ray, first lit pixel, lit count; the traced pixels are the
    lit ones and their unlit 4-neighbours, a row's contiguous, the regions being convex): out
    (flat 240*240, 0 where unlit), the surface ids and the edge distances (-1: near a cylinder's
    outline) into the images idp, eimg ((240 + 2)**2; where not traced -1 and inf, kept); then the
    edge pixels (module docstring) into flagged (traced indices, trace_of: of each pixel of the
    images), found by a vector pass over the images (_flag_map into flag) and a scan of its 8-byte
    words (flag_words, a view of flag: the few nonzero words looked into). Returns how many. Every
    loop but the last is contiguous (vector code): per pixel the scatter, the neighbour search and
    the compaction took 0.3 ms."""
    out[:] = 0.0
    for r in range(spans.shape[0]):
        t0, p0, n_traced = spans[r, 0], spans[r, 1], spans[r, 2]
        k0, q0, n_lit = spans[r, 3], spans[r, 4], spans[r, 5]
        _blend(va[k0:k0 + n_lit], vb[k0:k0 + n_lit], fr[k0:k0 + n_lit], out[q0:q0 + n_lit])
        idp[p0:p0 + n_traced] = sids[t0:t0 + n_traced]
        eimg[p0:p0 + n_traced] = edges[t0:t0 + n_traced]
    width = int(math.sqrt(idp.size) + 0.5)
    c0 = width + 1
    length = idp.size - 2 * width - 2
    _flag_map(idp[c0:c0 + length], idp[c0 - 1:c0 - 1 + length], idp[c0 + 1:c0 + 1 + length],
              idp[c0 - width:c0 - width + length], idp[c0 + width:c0 + width + length], litp[c0:c0 + length],
              eimg[c0:c0 + length], edge_limit, flag[:length])
    n_flagged = 0
    for w in range(flag_words.size):
        if flag_words[w] != 0:
            for i in range(8 * w, min(8 * w + 8, length)):
                if flag[i]:
                    flagged[n_flagged] = trace_of[c0 + i]
                    n_flagged += 1
    return n_flagged


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _sub_rays(flagged, start, stop, rays, ru, rv, sub, out):
    """The sub-pixel rays (but the centre's) of the edge pixels flagged[start:stop] into out (3, ...):
    the pixel's ray plus the offsets times the lens's derivatives, normalised. Returns how many."""
    j = 0
    for f in range(start, stop):
        k = flagged[f]
        rx, ry, rz = rays[0, k], rays[1, k], rays[2, k]
        ax, ay, az = ru[0, k], ru[1, k], ru[2, k]
        bx, by, bz = rv[0, k], rv[1, k], rv[2, k]
        for i in range(1, sub.shape[0]):
            du, dv = sub[i, 0], sub[i, 1]
            cx = rx + du * ax + dv * bx
            cy = ry + du * ay + dv * by
            cz = rz + du * az + dv * bz
            nr = 1.0 / math.sqrt(cx * cx + cy * cy + cz * cz)
            out[0, j] = cx * nr
            out[1, j] = cy * nr
            out[2, j] = cz * nr
            j += 1
    return j


@njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
def _sub_accumulate(flagged, start, stop, per, va, vb, fr, pix, out):
    """The edge pixels flagged[start:stop]: the mean of their centre (in out) and their per
    sub-rays' values (va, vb, fr in order)."""
    inv = 1.0 / (per + 1)
    j = 0
    for f in range(start, stop):
        q = pix[flagged[f]]
        total = out[q]
        for i in range(per):
            total += va[j] + fr[j] * (vb[j] - va[j])
            j += 1
        out[q] = total * inv


@njit(cache=True, nogil=True, error_model="numpy")
def _cull(px, py, pz, cyl, box, px_rad, bins, counts, near, order, lo, hi, tmax, objf):
    """The objects' azimuth intervals seen from (px, py, pz) into the bins, nearest first (module
    docstring); near[k] = the horizontal distance to object k's nearest point; tmax[b] = the
    steepest upward slope from the camera to the top of an object of bin b (a ray climbing more
    steeply passes over them all); objf, each object's terms that depend on the camera alone:
    a cylinder's (near, camera - centre x, y, |camera - centre|^2 - r^2, r, z of the top, alpha0, 1 / r),
    a box's (near, the camera in its frame x, y, cos, sin of its yaw, half x, y, z of the top)."""
    n_cyl = cyl.shape[0]
    n_obj = n_cyl + box.shape[0]
    n_bins = counts.size
    for k in range(n_obj):
        if k < n_cyl:
            ox = cyl[k, 0] - px
            oy = cyl[k, 1] - py
            r = cyl[k, 2]
            rho = math.sqrt(ox * ox + oy * oy)
            near[k] = max(rho - r, 0.0)
            if rho <= r * 1.000001 + 1e-9:
                lo[k], hi[k] = -4.0 * math.pi, 4.0 * math.pi       # around the camera: every bin
            else:
                centre = math.atan2(oy, ox)
                half = math.asin(min(1.0, r / rho)) + 3.0 * px_rad
                lo[k], hi[k] = centre - half, centre + half
        else:
            j = k - n_cyl
            cx, cy, cs, sn, hx, hy = box[j, 0], box[j, 1], box[j, 2], box[j, 3], box[j, 4], box[j, 5]
            ox = px - cx
            oy = py - cy
            lx = cs * ox + sn * oy
            ly = -sn * ox + cs * oy
            ex = max(abs(lx) - hx, 0.0)
            ey = max(abs(ly) - hy, 0.0)
            near[k] = math.sqrt(ex * ex + ey * ey)
            if ex == 0.0 and ey == 0.0:
                lo[k], hi[k] = -4.0 * math.pi, 4.0 * math.pi
            else:
                centre = math.atan2(cy - py, cx - px)
                dmin = np.inf
                dmax = -np.inf
                for sx in (-1.0, 1.0):
                    for sy in (-1.0, 1.0):
                        wx = cx + cs * sx * hx - sn * sy * hy - px
                        wy = cy + sn * sx * hx + cs * sy * hy - py
                        d = math.atan2(wy, wx) - centre
                        if d > math.pi:
                            d -= 2.0 * math.pi
                        elif d < -math.pi:
                            d += 2.0 * math.pi
                        dmin = min(dmin, d)
                        dmax = max(dmax, d)
                lo[k] = centre + dmin - 3.0 * px_rad
                hi[k] = centre + dmax + 3.0 * px_rad
    for k in range(n_obj):
        objf[k, 0] = near[k]
        if k < n_cyl:
            ox, oy, r = px - cyl[k, 0], py - cyl[k, 1], cyl[k, 2]
            objf[k, 1], objf[k, 2], objf[k, 3] = ox, oy, ox * ox + oy * oy - r * r
            objf[k, 4], objf[k, 5], objf[k, 6], objf[k, 7] = r, cyl[k, 3], cyl[k, 4], 1.0 / r
        else:
            j = k - n_cyl
            cx, cy, cs, sn = box[j, 0], box[j, 1], box[j, 2], box[j, 3]
            objf[k, 1], objf[k, 2] = cs * (px - cx) + sn * (py - cy), -sn * (px - cx) + cs * (py - cy)
            objf[k, 3], objf[k, 4], objf[k, 5], objf[k, 6], objf[k, 7] = cs, sn, box[j, 4], box[j, 5], box[j, 6]
    # nearest first: insertion sort (a few dozen objects)
    for k in range(n_obj):
        order[k] = k
    for i in range(1, n_obj):
        key = order[i]
        j = i - 1
        while j >= 0 and near[order[j]] > near[key]:
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = key
    counts[:] = 0
    tmax[:] = -np.inf
    scale = n_bins / (2.0 * math.pi)
    for i in range(n_obj):
        k = order[i]
        rise = pz - (cyl[k, 3] if k < n_cyl else box[k - n_cyl, 6])     # the top above the camera
        slope = rise / max(near[k], 1e-9) if rise > 0.0 else 0.0
        b0 = int(math.floor((lo[k] + math.pi) * scale))
        b1 = int(math.floor((hi[k] + math.pi) * scale))
        if b1 - b0 + 1 >= n_bins:
            b0, b1 = 0, n_bins - 1
        for b in range(b0, b1 + 1):
            bb = b % n_bins
            bins[bb, counts[bb]] = k
            counts[bb] += 1
            tmax[bb] = max(tmax[bb], slope)


@njit(cache=True, nogil=True)
def _indexed_median(values, index, buf):
    """The median (lower middle) of the finite values[index], by quickselect in buf (no allocation);
    inf if there are none (all sky)."""
    m = 0
    for k in range(index.size):
        v = values[index[k]]
        if v < np.inf:
            buf[m] = v
            m += 1
    if m == 0:
        return np.inf
    target = m // 2
    lo, hi = 0, m - 1
    while lo < hi:
        mid = (lo + hi) // 2                       # median of three as the pivot
        a, b, c = buf[lo], buf[mid], buf[hi]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while buf[i] < pivot:
                i += 1
            while buf[j] > pivot:
                j -= 1
            if i <= j:
                buf[i], buf[j] = buf[j], buf[i]
                i += 1
                j -= 1
        if target <= j:
            hi = j
        elif target >= i:
            lo = i
        else:
            break
    return buf[target]


# --------------------------------------------------------------------------------------------
# Worlds


def _world_rng(name: str, seed: int) -> np.random.Generator:
    # a stable per-world stream (crc32, not hash(), which is salted per process)
    return np.random.default_rng([int(seed), zlib.crc32(("world:" + name).encode("utf-8"))])


class World(ABC):
    """A scene with geometry the camera flies through. ``scene`` textures every surface (and is
    the sky or the panorama at infinity); ``flight_volume`` is where trajectories may fly."""

    name: str
    scene: Scene
    seed: int
    flight_volume: FlightVolume

    @abstractmethod
    def renderer(self, lens: Lens = NOMINAL_LENS):
        """A renderer of this world through ``lens``: render_pose(camera_to_ned, position_ned) ->
        float32 (240, 240) radiance in [0, 1], median_depth() of the last render, sibling()."""

    def describe(self) -> dict:
        """JSON-able: the name, scene, seed, dimensions and flight volume."""
        return {"name": self.name, "scene": self.scene.name, "seed": self.seed,
                "flight_volume": {"centre_ned": list(self.flight_volume.centre_ned),
                                  "half_extent_m": list(self.flight_volume.half_extent_m)},
                "dimensions": self._dimensions()}

    @abstractmethod
    def _dimensions(self) -> dict:
        ...

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, scene={self.scene.name!r}, seed={self.seed})"


class PanoramaWorld(World):
    """Today's world: the scene at infinity (render.FisheyeRenderer, its frames bit for bit)."""

    def __init__(self, scene: Scene, seed: int):
        self.name = "panorama"
        self.scene = scene
        self.seed = seed
        self.flight_volume = UNBOUNDED

    def renderer(self, lens: Lens = NOMINAL_LENS) -> FisheyeRenderer:
        renderer = FisheyeRenderer(self.scene, lens=lens)
        renderer.world = self
        return renderer

    def _dimensions(self) -> dict:
        return {"distance_m": "inf"}


class GeometryWorld(World):
    """A world of surfaces at finite distance: an enclosing box seen from inside and/or a ground
    plane with the sky above, vertical cylinders and boxes standing on the ground; rendered by
    WorldRenderer. Built once (the textures take about a second); read-only afterwards."""

    def __init__(self, name: str, scene: Scene, seed: int, flight_volume: FlightVolume, *,
                 enclosure: tuple[float, float, float, float, float, float] | None = None, ground: bool = False,
                 cylinders: np.ndarray | None = None, boxes: np.ndarray | None = None, dimensions: dict | None = None,
                 textures: Textures | None = None):
        self.name = name
        self.scene = scene
        self.seed = seed
        self.flight_volume = flight_volume
        self.textures = textures if textures is not None else Textures(scene, with_sky=enclosure is None)
        cyl = np.zeros((0, 5)) if cylinders is None else np.asarray(cylinders, dtype=np.float64).reshape(-1, 5)
        box = np.zeros((0, 7)) if boxes is None else np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
        self.cylinders = np.ascontiguousarray(cyl)     # cx, cy (NED), radius, z of the top (< 0), alpha0
        self.boxes = np.ascontiguousarray(box)         # cx, cy, cos yaw, sin yaw, half x, half y (local), z top
        self.enclosure = np.array(enclosure if enclosure is not None else (0.0,) * 6, dtype=np.float64)
        self.opts = np.array([enclosure is not None, bool(ground), len(cyl), len(box)], dtype=np.int64)
        rng = _world_rng(name, seed)
        n_surf = _FIRST_OBJECT + 2 * len(cyl) + _BOX_FACES * len(box)
        period_s, period_t = 1.0 / _INV_PERIOD_S, 1.0 / _INV_PERIOD_T
        self.surfaces = np.stack([rng.uniform(0.0, period_s, n_surf), rng.uniform(0.0, period_t, n_surf)], axis=1)
        self._dims = dict(dimensions or {})
        for a in (self.cylinders, self.boxes, self.enclosure, self.opts, self.surfaces):
            a.flags.writeable = False

    def renderer(self, lens: Lens = NOMINAL_LENS, supersample: int = SUPERSAMPLE) -> "WorldRenderer":
        return WorldRenderer(self, lens, supersample)

    def _dimensions(self) -> dict:
        return self._dims


def _box_world(name: str, scene: Scene, seed: int, size: tuple[float, float, float],
               volume: FlightVolume) -> GeometryWorld:
    north, east, height = size
    enclosure = (-north / 2, north / 2, -east / 2, east / 2, -height, 0.0)
    return GeometryWorld(name, scene, seed, volume, enclosure=enclosure,
                         dimensions={"north_m": north, "east_m": east, "height_m": height,
                                     "floor_z_m": 0.0, "ceiling_z_m": -height})


def _rect_distance(x, y, half_x: float, half_y: float):
    """Distance from points to the axis-aligned rectangle |x| <= half_x, |y| <= half_y (0 inside)."""
    return np.hypot(np.maximum(np.abs(x) - half_x, 0.0), np.maximum(np.abs(y) - half_y, 0.0))


def _box_outline(cx, cy, yaw, hx, hy, step: float = 0.05) -> np.ndarray:
    """Points (K, 2) every `step` metres along a rotated rectangle's outline."""
    k = max(2, int(math.ceil(2 * max(hx, hy) / step)) + 1)
    a = np.linspace(-1.0, 1.0, k)
    one = np.ones(k)
    local = np.concatenate([np.stack([a * hx, one * hy], 1), np.stack([a * hx, -one * hy], 1),
                            np.stack([one * hx, a * hy], 1), np.stack([-one * hx, a * hy], 1)])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([cx + c * local[:, 0] - s * local[:, 1], cy + s * local[:, 0] + c * local[:, 1]], 1)


def _field_world(scene: Scene, seed: int) -> GeometryWorld:
    """The field: ground, sky, FIELD_POLES poles, FIELD_TREES trunks and one or two walls, placed
    by rejection from the seed: FIELD_CLEARANCE_M + their radius from the flight volume's footprint,
    within FIELD_REACH_M of it, 0.5 m apart, and at least FIELD_MIN_WIDTH_PX wide from its farthest
    corner (so that the near-miss supersampling always sees them)."""
    rng = _world_rng("field", seed)
    vol = FIELD_VOLUME
    cn, ce = vol.centre_ned[0], vol.centre_ned[1]
    hn, he = vol.half_extent_m[0], vol.half_extent_m[1]
    corners = np.array([[cn + sx * hn, ce + sy * he] for sx in (-1, 1) for sy in (-1, 1)])
    reach = FIELD_CLEARANCE_M + FIELD_REACH_M
    circles: list[tuple[float, float, float]] = []          # (x, y, r) of the placed cylinders
    outlines: list[np.ndarray] = []
    boxes, cylinders, objects = [], [], []

    def clear_of_others(points: np.ndarray, r: float) -> bool:
        for (x, y, rr) in circles:
            if np.min(np.hypot(points[:, 0] - x, points[:, 1] - y)) < r + rr + 0.5:
                return False
        for outline in outlines:
            d = np.hypot(points[:, None, 0] - outline[None, :, 0], points[:, None, 1] - outline[None, :, 1])
            if np.min(d) < r + 0.5:
                return False
        return True

    n_walls = int(rng.integers(1, 3))
    for _ in range(n_walls):
        for _attempt in range(2000):
            length, thick = rng.uniform(3.0, 7.0), rng.uniform(0.2, 0.4)
            height, yaw = rng.uniform(2.2, 3.5), rng.uniform(-math.pi, math.pi)
            x = cn + rng.uniform(-hn - reach, hn + reach)
            y = ce + rng.uniform(-he - reach, he + reach)
            outline = _box_outline(x, y, yaw, length / 2, thick / 2)
            dist = _rect_distance(outline[:, 0] - cn, outline[:, 1] - ce, hn, he)
            if dist.min() < FIELD_CLEARANCE_M or dist.min() > FIELD_REACH_M or not clear_of_others(outline, 0.0):
                continue
            outlines.append(outline)
            boxes.append((x, y, math.cos(yaw), math.sin(yaw), length / 2, thick / 2, -height))
            objects.append({"kind": "wall", "north_m": x, "east_m": y, "length_m": length, "thickness_m": thick,
                            "height_m": height, "yaw_deg": math.degrees(yaw)})
            break
    for kind, count, r_range, h_range in (("pole", FIELD_POLES, (0.05, 0.1), (3.0, 8.0)),
                                          ("tree", FIELD_TREES, (0.15, 0.35), (4.0, 10.0))):
        for _ in range(count):
            for _attempt in range(2000):
                r, height = rng.uniform(*r_range), rng.uniform(*h_range)
                x = cn + rng.uniform(-hn - reach, hn + reach)
                y = ce + rng.uniform(-he - reach, he + reach)
                dist = float(_rect_distance(np.array(x - cn), np.array(y - ce), hn, he))
                far = float(np.max(np.hypot(corners[:, 0] - x, corners[:, 1] - y)))
                if dist < FIELD_CLEARANCE_M + r or dist > FIELD_REACH_M \
                        or 2 * r / far < FIELD_MIN_WIDTH_PX * _NOMINAL_RAD_PER_PX \
                        or not clear_of_others(np.array([[x, y]]), r):
                    continue
                circles.append((x, y, r))
                cylinders.append((x, y, r, -height, rng.uniform(-math.pi, math.pi)))
                objects.append({"kind": kind, "north_m": x, "east_m": y, "radius_m": r, "height_m": height})
                break
    return GeometryWorld("field", scene, seed, vol, ground=True, cylinders=np.array(cylinders),
                         boxes=np.array(boxes), dimensions={"ground_z_m": 0.0, "sky": "scene panorama at infinity",
                                                            "objects": objects})


_FLIGHT_VOLUMES = {"panorama": UNBOUNDED, "room": ROOM_VOLUME, "corridor": CORRIDOR_VOLUME, "field": FIELD_VOLUME}


def flight_volume(world: str | World) -> FlightVolume:
    """The flight volume of a world, or of the world named (WORLD_NAMES) without building it: the
    same for every scene and seed (the field's objects keep away from it)."""
    if isinstance(world, World):
        return world.flight_volume
    if world not in _FLIGHT_VOLUMES:
        raise ValueError(f"unknown world {world!r}; the worlds are {', '.join(WORLD_NAMES)}")
    return _FLIGHT_VOLUMES[world]


def make_world(name: str, scene: str | Scene = "A", seed: int = 0) -> World:
    """The world ``name`` (WORLD_NAMES) textured with the scene ``scene`` (a name of
    scenes.SCENE_NAMES or CONTROLS, made with ``seed``, or a Scene itself), its geometry placed from
    ``seed``. The same (name, scene, seed) always builds the same world."""
    if name not in WORLD_NAMES:
        raise ValueError(f"unknown world {name!r}; the worlds are {', '.join(WORLD_NAMES)}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"a world's seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    if isinstance(scene, Scene):
        the_scene = scene
    elif isinstance(scene, str) and scene in WORLD_SCENES:
        the_scene = make_scene(scene, seed)
    else:
        raise ValueError(f"unknown scene {scene!r} for the {name} world; the scenes are {', '.join(WORLD_SCENES)}")
    if name == "panorama":
        return PanoramaWorld(the_scene, seed)
    if name == "room":
        return _box_world("room", the_scene, seed, ROOM_SIZE_M, ROOM_VOLUME)
    if name == "corridor":
        return _box_world("corridor", the_scene, seed, CORRIDOR_SIZE_M, CORRIDOR_VOLUME)
    return _field_world(the_scene, seed)


# --------------------------------------------------------------------------------------------
# The renderer


class _Batch:
    """The buffers of a batch of rays: the block buffers of _trace_look and, for up to ``size``
    rays, the look-ups as remap maps (rows, cols), their fetched values, and each ray's surface id,
    distance and near-miss flag (flat)."""

    def __init__(self, size: int):
        rows = -(-size // _MAX_MAP_COLS)
        cols = -(-size // rows)
        shape = (rows, cols)
        self.size = size
        self.block = [np.empty(BLOCK_RAYS) for _ in range(7)] + [np.empty(BLOCK_RAYS, np.int32),
                                                                 np.empty(BLOCK_RAYS, np.uint8),
                                                                 np.empty(BLOCK_RAYS, np.int32), np.empty(BLOCK_RAYS),
                                                                 np.empty(BLOCK_RAYS), np.empty(BLOCK_RAYS),
                                                                 np.empty(BLOCK_RAYS), np.empty(BLOCK_RAYS)]
        # maps: padding entries (beyond size) look at a valid texel
        self.maps = [np.full(shape, 1.5, np.float32) for _ in range(4)]     # ax, ay, bx, by
        self.fr = np.zeros(shape, np.float32)
        self.va = np.empty(shape, np.float32)
        self.vb = np.empty(shape, np.float32)
        self.sids = np.empty(size, np.int32)
        self.dists = np.empty(size, np.float64)
        self.misses = np.empty(size, np.uint8)
        self.edges = np.empty(size, np.float32)

    def flat(self):
        """The look-up outputs of _trace_look, flat views."""
        return [a.reshape(-1) for a in self.maps] + [self.fr.reshape(-1), self.sids, self.dists, self.misses,
                                                     self.edges]

    def fetch(self, atlas: np.ndarray, n: int | None = None) -> None:
        """va, vb = the atlas at the two look-ups of the first n rays (all: None), bilinear."""
        ax, ay, bx, by = self.maps
        if n is None:
            cv2.remap(atlas, ax, ay, cv2.INTER_LINEAR, dst=self.va, borderMode=cv2.BORDER_REPLICATE)
            cv2.remap(atlas, bx, by, cv2.INTER_LINEAR, dst=self.vb, borderMode=cv2.BORDER_REPLICATE)
        else:                                      # a single row (size <= _MAX_MAP_COLS): its first n
            cv2.remap(atlas, ax[:, :n], ay[:, :n], cv2.INTER_LINEAR, dst=self.va[:, :n],
                      borderMode=cv2.BORDER_REPLICATE)
            cv2.remap(atlas, bx[:, :n], by[:, :n], cv2.INTER_LINEAR, dst=self.vb[:, :n],
                      borderMode=cv2.BORDER_REPLICATE)


class WorldRenderer:
    """Draws a GeometryWorld through a lens (module docstring). One renderer per thread: it keeps
    its buffers; ``sibling()`` gives another with buffers of its own and the same read-only world.

    ``supersample`` is n for the edge pixels' n x n sub-rays (1: no geometric anti-aliasing, for
    comparisons)."""

    def __init__(self, world: GeometryWorld, lens: Lens = NOMINAL_LENS, supersample: int = SUPERSAMPLE):
        if not isinstance(lens, Lens):
            raise ValueError(f"the lens must be a sensor_core.optics.Lens, got {type(lens).__name__}")
        if isinstance(supersample, bool) or int(supersample) != supersample or not 1 <= supersample <= 8:
            raise ValueError(f"supersample is the sub-rays a side of an edge pixel, 1 to 8, got {supersample!r}")
        self.world = world
        self.scene = world.scene
        self.lens = lens
        self.supersample = int(supersample)
        size = geometry.IMAGE_SIZE
        lit = lens.lit_mask()
        pix = np.flatnonzero(lit.ravel())
        self.n_inside = pix.size
        # the traced pixels: the lit ones and their unlit 4-neighbours, also those just outside the
        # image, whose surfaces only serve to find the edges at the rim of the lit region (without
        # them an edge leaving through the rim went unseen there, and its pixels popped as it moved).
        # Positions in the id image with its border of one pixel: (row + 1, col + 1).
        side = size + 2
        lit_p = np.zeros((side, side), bool)
        lit_p[1:-1, 1:-1] = lit
        grown = lit_p.copy()
        grown[1:] |= lit_p[:-1]
        grown[:-1] |= lit_p[1:]
        grown[:, 1:] |= lit_p[:, :-1]
        grown[:, :-1] |= lit_p[:, 1:]
        tppix = np.flatnonzero(grown.ravel())
        self._n_traced = tppix.size
        tv, tu = np.divmod(tppix, side)
        tv, tu = tv - 1, tu - 1                            # image row and column (-1 or size: outside)
        inside = (tu >= 0) & (tu < size) & (tv >= 0) & (tv < size)
        tpix = np.where(inside, tv * size + tu, -1)
        is_lit = lit_p.ravel()[tppix]
        tu, tv = tu.astype(np.float64), tv.astype(np.float64)
        rays = lens.rays_at(tu, tv)
        if lens.is_nominal:
            rays[is_lit] = geometry.pixel_rays().reshape(-1, 3)[pix]     # geometry's own, exactly
        h = 0.5                                            # the lens's derivatives per pixel, central differences
        # (3, N): structure of arrays, for the vector loops
        self._rays = np.ascontiguousarray(rays.T)
        self._ru = np.ascontiguousarray(((lens.rays_at(tu + h, tv) - lens.rays_at(tu - h, tv)) / (2 * h)).T)
        self._rv = np.ascontiguousarray(((lens.rays_at(tu, tv + h) - lens.rays_at(tu, tv - h)) / (2 * h)).T)
        self._pix = pix.astype(np.int64)                   # lit pixels (raster order)
        self._tpix = tpix.astype(np.int64)                 # traced pixels' image index (-1: outside the image)
        self._tppix = tppix.astype(np.int64)               # their index in the id image with its border
        spans, lit_count = [], 0
        for row in np.unique(tv.astype(np.int64)):
            ts = np.flatnonzero(tv == row)
            ks = ts[is_lit[ts]]
            for run in (ts, ks):
                if run.size and (run[-1] - run[0] + 1 != run.size or tppix[run[-1]] - tppix[run[0]] != run.size - 1):
                    raise AssertionError("the traced and the lit pixels must be contiguous in every row")
            k0 = ks[0] if ks.size else ts[0]
            spans.append((ts[0], tppix[ts[0]], ts.size, k0, max(tpix[k0], 0), ks.size, lit_count))
            lit_count += ks.size
        self._spans = np.array(spans, dtype=np.int64).reshape(-1, 7)
        self._litp = lit_p.ravel().astype(np.uint8)        # lit, in the images with a border
        self._lit_traced = np.flatnonzero(is_lit)          # the traced index of each lit pixel (raster order)
        self._depth_index = self._lit_traced[::DEPTH_STRIDE].copy()     # median_depth's sample
        self._trace_of = np.full(side * side, -1, np.int64)
        self._trace_of[tppix] = np.arange(tppix.size)
        self._sub = _sub_offsets(self.supersample)
        self._per = self._sub.shape[0] - 1
        self._chunk_px = SUB_RAYS_MAX // max(self._per, 1)
        self._kfoot_c = lens.focal_scale / TEXTURE_RADIUS_M
        self._kfoot_s = self._kfoot_c * sub_footprint(self.supersample)
        self._px_rad = lens.rad_per_px
        # an edge farther from a pixel's ray than its farthest sub-pixel sample changes none of them
        self._edge_limit = EDGE_MARGIN * float(np.hypot(self._sub[:, 0], self._sub[:, 1]).max()) \
            if self._per else 0.0
        for a in (self._rays, self._ru, self._rv, self._pix, self._tpix, self._tppix, self._spans, self._litp,
                  self._trace_of, self._lit_traced, self._depth_index, self._sub):
            a.flags.writeable = False
        self._allocate()

    def _allocate(self) -> None:
        """The per-renderer buffers (a sibling gets its own)."""
        size = geometry.IMAGE_SIZE
        w = self.world
        n_obj = len(w.cylinders) + len(w.boxes)
        side = size + 2
        self._idp = np.full(side * side, -1, np.int32)
        self._eimg = np.full(side * side, np.inf, np.float32)
        self._flag = np.zeros(-(-(side * side) // 8) * 8, np.uint8)          # whole 8-byte words
        self._flag_words = self._flag.view(np.uint64)
        self._flagged = np.empty(self._n_traced, np.int64)
        self._centre = _Batch(self._n_traced)
        self._subs = _Batch(min(SUB_RAYS_MAX, self._chunk_px * max(self._per, 1)))
        self._sub_rays = np.empty((3, self._subs.size), np.float64)
        self._bins = np.zeros((AZIMUTH_BINS, max(n_obj, 1)), np.int64)
        self._counts = np.zeros(AZIMUTH_BINS, np.int64)
        self._near = np.zeros(max(n_obj, 1), np.float64)
        self._order = np.zeros(max(n_obj, 1), np.int64)
        self._lo = np.zeros(max(n_obj, 1), np.float64)
        self._hi = np.zeros(max(n_obj, 1), np.float64)
        self._tmax = np.zeros(AZIMUTH_BINS, np.float64)
        self._objf = np.zeros((max(n_obj, 1), 8), np.float64)
        self._median_buf = np.empty(self._depth_index.size, np.float64)
        self._median: float | None = None
        self._rendered = False
        self.last_supersampled = 0

    def sibling(self) -> "WorldRenderer":
        """A renderer of the same world and lens with buffers of its own (the rays and textures
        are shared, read-only), for a second camera on another thread."""
        other = copy.copy(self)
        other._allocate()
        return other

    def _prepare(self, camera_to_ned, position_ned):
        m = np.ascontiguousarray(camera_to_ned, dtype=np.float64)
        p = np.ascontiguousarray(position_ned, dtype=np.float64)
        if m.shape != (3, 3) or p.shape != (3,):
            raise ValueError(f"render_pose takes a 3x3 rotation and a position of 3, got {m.shape} and {p.shape}")
        w = self.world
        if w.opts[2] + w.opts[3] > 0:
            _cull(p[0], p[1], p[2], w.cylinders, w.boxes, self._px_rad, self._bins, self._counts, self._near,
                  self._order, self._lo, self._hi, self._tmax, self._objf)
        return m, p

    def _trace(self, rays, n, m, p, kfoot, batch: _Batch, edges: bool = True) -> None:
        """Trace n rays into batch; edges: work out their distances to the edges (the pixel-centre
        rays; the sub-rays need not, and skip the outlines' square roots)."""
        w, tex = self.world, self.world.textures
        limit = self._edge_limit if edges else 0.0
        _trace_look(rays, 0, n, m, p, kfoot, self._px_rad, limit, w.opts, w.enclosure, w.surfaces, self._objf,
                    self._bins, self._counts, self._tmax, tex.amap, tex.sky_frame, tex.sky_map,
                    *batch.block, *batch.flat())

    def render_pose(self, camera_to_ned: np.ndarray, position_ned: np.ndarray) -> np.ndarray:
        """Image (240, 240) float32 radiance in [0, 1] of the camera with rotation ``camera_to_ned``
        (camera components to NED) at ``position_ned`` (m); 0 where the lens lights nothing."""
        m, p = self._prepare(camera_to_ned, position_ned)
        atlas = self.world.textures.atlas
        centre = self._centre
        self._trace(self._rays, self._n_traced, m, p, self._kfoot_c, centre)
        centre.fetch(atlas)
        size = geometry.IMAGE_SIZE
        image = np.empty(size * size, np.float32)
        n_flagged = _frame_finish(centre.va.reshape(-1), centre.vb.reshape(-1), centre.fr.reshape(-1), centre.sids,
                                  centre.edges, self._edge_limit, self._spans, self._litp, self._trace_of, image,
                                  self._idp, self._eimg, self._flag, self._flag_words, self._flagged)
        if self._per:
            subs = self._subs
            for start in range(0, n_flagged, self._chunk_px):
                stop = min(start + self._chunk_px, n_flagged)
                count = _sub_rays(self._flagged, start, stop, self._rays, self._ru, self._rv, self._sub,
                                  self._sub_rays)
                self._trace(self._sub_rays, count, m, p, self._kfoot_s, subs, edges=False)
                subs.fetch(atlas, count)
                _sub_accumulate(self._flagged, start, stop, self._per, subs.va.reshape(-1), subs.vb.reshape(-1),
                                subs.fr.reshape(-1), self._tpix, image)
        self.last_supersampled = n_flagged
        self._median = None
        self._rendered = True
        return image.reshape(size, size)

    def median_depth(self) -> float:
        """The median distance (m along the ray) of the surfaces seen over the lit image circle in the
        last render (every DEPTH_STRIDE-th lit pixel, module docstring): the sky, at infinity, moves
        nothing by translation and is left out (inf if the camera sees only sky); nan before the
        first render. v/D, the truth's translation speed over it, is then the translational flow
        where there is any (docs/conventions.md section 14)."""
        if not self._rendered:
            return math.nan
        if self._median is None:
            self._median = float(_indexed_median(self._centre.dists, self._depth_index, self._median_buf))
        return self._median

    def depth_image(self) -> np.ndarray:
        """The last render's distance of every pixel's centre ray, (240, 240) float64: metres, inf
        for the sky, nan where the lens lights nothing."""
        size = geometry.IMAGE_SIZE
        image = np.full(size * size, np.nan)
        image[self._pix] = self._centre.dists[self._lit_traced]
        return image.reshape(size, size)

    def surface_image(self) -> np.ndarray:
        """The last render's surface id of every pixel's centre ray, (240, 240) int32 (-1 unlit)."""
        size = geometry.IMAGE_SIZE
        return self._idp.reshape(size + 2, size + 2)[1:-1, 1:-1].copy()

    def render_rays(self, camera_to_ned: np.ndarray, position_ned: np.ndarray, rays: np.ndarray,
                    footprint: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Radiance, distance (m) and surface id of arbitrary camera-frame rays (..., 3), each
        looked up as a pixel centre (texture footprint ``footprint`` x a pixel's) without
        supersampling: for references and tests (allocates its buffers)."""
        rays = np.asarray(rays, dtype=np.float64)
        shape = rays.shape[:-1]
        flat = rays.reshape(-1, 3)
        flat = np.ascontiguousarray((flat / np.linalg.norm(flat, axis=1, keepdims=True)).T)
        m, p = self._prepare(camera_to_ned, position_ned)
        n = flat.shape[1]
        values, dists, sids = np.empty(n), np.empty(n), np.empty(n, np.int64)
        batch = _Batch(min(n, SUB_RAYS_MAX))
        for k0 in range(0, n, batch.size):
            count = min(batch.size, n - k0)
            self._trace(np.ascontiguousarray(flat[:, k0:k0 + count]), count, m, p, self._kfoot_c * footprint, batch,
                        edges=False)
            batch.fetch(self.world.textures.atlas, count)
            va, vb, fr = (a.reshape(-1)[:count].astype(np.float64) for a in (batch.va, batch.vb, batch.fr))
            values[k0:k0 + count] = va + fr * (vb - va)
            dists[k0:k0 + count] = batch.dists[:count]
            sids[k0:k0 + count] = batch.sids[:count]
        return values.reshape(shape), dists.reshape(shape), sids.reshape(shape)

    def render_reference(self, camera_to_ned: np.ndarray, position_ned: np.ndarray, n: int = 4,
                         footprint: float | None = None) -> np.ndarray:
        """The slow brute-force reference: every lit pixel the mean of an n x n regular grid of
        exact sub-pixel rays of the lens, each looked up with a texture footprint ``footprint`` x a
        pixel's (None: sub_footprint's rule for that grid, the texture blur of render_pose; 1 / n:
        each sample its own footprint's level, the box-filtered supersampling of the finer
        levels); float64 (240, 240)."""
        size = geometry.IMAGE_SIZE
        v, u = np.divmod(self._pix, size)
        offs = (np.arange(n) + 0.5) / n - 0.5
        factor = sub_footprint(n, (n * n - 1) / (12.0 * n * n)) if footprint is None else footprint
        total = np.zeros(self.n_inside)
        for ou in offs:
            for ov in offs:
                total += self.render_rays(camera_to_ned, position_ned, self.lens.rays_at(u + ou, v + ov), factor)[0]
        image = np.zeros(size * size)
        image[self._pix] = total / (n * n)
        return image.reshape(size, size)
