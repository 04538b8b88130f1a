"""Telescope pupils sampled on the centred pupil grid.

A pupil is an array ``(resolution, resolution)`` of *amplitude transmission* in [0, 1]: the
fraction of each pixel's area that is open. It multiplies the complex field, and it is the
weight of every average over the pupil (modal projections, rms, PSD). Pixel ``k`` of the grid
sits at ``(k - (resolution - 1) / 2) * dx`` with ``dx = grid_diameter / resolution``
(:func:`polypwfs.optics.fourier.centred_coordinates`), so the optical axis falls between the four
central pixels of an even grid and a symmetric aperture gives an exactly symmetric array.

Anti-aliasing: each pixel is sampled at ``supersampling x supersampling`` sub-pixel centres and
the open fraction is the mean of the binary aperture over them. ``supersampling=1`` gives a
binary pupil (a pixel is open when its centre is). With the default 4 the area of a disc is
right to a few 1e-5 at 200 pixels across, against ~1e-3 for a binary mask.

Keck geometry (Keck Observatory; Nelson & Mast 1985, Proc. SPIE 0628): 36 hexagonal segments
1.8 m corner to corner (1.5588 m flat to flat) in three rings around a missing central segment,
10.95 m circumscribed diameter, a 2.6 m central obscuration and six spider arms.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..config import TelescopeConfig
from .fourier import centred_coordinates

__all__ = [
    "KECK_SEGMENT_CIRCUMRADIUS",
    "KECK_CIRCUMSCRIBED_DIAMETER",
    "KECK_OBSTRUCTION_DIAMETER",
    "KECK_SPIDER_WIDTH",
    "circular_pupil",
    "keck_segment_centres",
    "keck_pupil",
    "keck_segment_labels",
    "pupil_from_config",
]

KECK_SEGMENT_CIRCUMRADIUS = 0.9
"""Keck segment circumradius [m] (1.8 m corner to corner)."""

KECK_CIRCUMSCRIBED_DIAMETER = 10.95
"""Circumscribed diameter of the Keck primary [m] (gapless layout of 1.8 m segments)."""

KECK_OBSTRUCTION_DIAMETER = 2.6
"""Diameter of the Keck central obscuration [m]."""

KECK_SPIDER_WIDTH = 0.0245
"""Width of a Keck secondary-support spider arm [m]."""

Aperture = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Binary aperture: (x, y) [m], any shape -> bool array of the same shape (True = open)."""


def _sample(aperture: Aperture, resolution: int, grid_diameter: float, supersampling: int) -> np.ndarray:
    """Open fraction of each pixel, averaging ``aperture`` over sub-pixel centres.

    Returns
    -------
    ndarray, shape (resolution, resolution), float64 in [0, 1]; axis 0 is y, axis 1 is x.
    """
    if supersampling < 1:
        raise ValueError(f"supersampling: {supersampling} must be >= 1")
    dx = grid_diameter / resolution
    x = centred_coordinates(resolution, dx)
    # sub-pixel centres, symmetric about the pixel centre: offsets (j - (s - 1)/2) dx / s
    offsets = centred_coordinates(supersampling, dx / supersampling)
    shape = (resolution, resolution)
    out = np.zeros(shape)
    for oy in offsets:
        yy = np.broadcast_to((x + oy)[:, None], shape)
        for ox in offsets:
            out += aperture(np.broadcast_to(x + ox, shape), yy)
    return out / supersampling**2


def _spider_blocked(x: np.ndarray, y: np.ndarray, n_spiders: int, width: float, angle: float) -> np.ndarray:
    """True where one of ``n_spiders`` arms (half-lines from the centre, ``width`` wide [m],
    the first at ``angle`` [rad] from +x, counter-clockwise) blocks the beam."""
    blocked = np.zeros(np.shape(x), dtype=bool)
    for k in range(n_spiders):
        theta = angle + 2.0 * np.pi * k / n_spiders
        along = x * np.cos(theta) + y * np.sin(theta)
        across = -x * np.sin(theta) + y * np.cos(theta)
        blocked |= (along >= 0.0) & (np.abs(across) <= width / 2.0)
    return blocked


def circular_pupil(
    resolution: int,
    diameter: float,
    obstruction_diameter: float = 0.0,
    n_spiders: int = 0,
    spider_width: float = 0.0,
    spider_angle_deg: float = 0.0,
    *,
    supersampling: int = 4,
) -> np.ndarray:
    """Circular pupil with a central obstruction and spider arms, filling the grid.

    The grid is ``resolution`` pixels across ``diameter`` (pixel ``dx = diameter / resolution``),
    so the disc touches the grid edges.

    Parameters
    ----------
    resolution : int
        Pixels across the grid (and the pupil diameter).
    diameter : float
        Pupil diameter [m].
    obstruction_diameter : float
        Diameter of the central obstruction [m]; 0 for none.
    n_spiders : int
        Number of spider arms, evenly spaced in angle, each a half-line from the centre.
    spider_width : float
        Width of each arm [m].
    spider_angle_deg : float
        Angle of the first arm from the +x axis (array axis 1), counter-clockwise towards +y
        (array axis 0) [deg].
    supersampling : int
        Sub-samples per pixel and axis for the anti-aliasing; 1 gives a binary pupil.

    Returns
    -------
    ndarray, shape (resolution, resolution), float64
        Amplitude transmission in [0, 1]. Open area = ``sum(pupil) * dx**2``.
    """
    radius = diameter / 2.0
    r_obs = obstruction_diameter / 2.0
    angle = np.deg2rad(spider_angle_deg)

    def aperture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r2 = x * x + y * y
        open_ = (r2 <= radius**2) & (r2 >= r_obs**2)
        if n_spiders and spider_width > 0:
            open_ &= ~_spider_blocked(x, y, n_spiders, spider_width, angle)
        return open_

    return _sample(aperture, resolution, diameter, supersampling)


def keck_segment_centres(segment_gap: float = 0.0) -> np.ndarray:
    """Centres of the 36 Keck segments [m], shape (36, 2) as (x, y).

    The segments sit on a hexagonal lattice of pitch ``sqrt(3) * 0.9 m + segment_gap`` (flat to
    flat plus gap); neighbours lie along 0, 60, ..., 300 degrees from +x, so each segment has flat
    sides facing +-x and corners at 30 + 60 k degrees. The three rings hold 6, 12 and 18 segments;
    the central site is empty.
    """
    pitch = np.sqrt(3.0) * KECK_SEGMENT_CIRCUMRADIUS + segment_gap
    e1 = np.array([1.0, 0.0])
    e2 = np.array([0.5, np.sqrt(3.0) / 2.0])
    centres = []
    for q in range(-3, 4):
        for r in range(-3, 4):
            ring = max(abs(q), abs(r), abs(q + r))  # hexagonal (cube) distance from the centre
            if 1 <= ring <= 3:
                centres.append(pitch * (q * e1 + r * e2))
    return np.array(centres)  # (36, 2)


def keck_pupil(
    resolution: int,
    grid_diameter: float = 10.0,
    *,
    segment_gap: float = 0.0,
    obstruction_diameter: float = KECK_OBSTRUCTION_DIAMETER,
    spider_width: float = KECK_SPIDER_WIDTH,
    supersampling: int = 4,
) -> np.ndarray:
    """Keck-like segmented pupil on a grid ``grid_diameter`` wide.

    36 hexagons of circumradius 0.9 m on a lattice of pitch ``1.5588 m + segment_gap``
    (:func:`keck_segment_centres`), a circular central obscuration and six spider arms along
    30 + 60 k degrees (the seams between the ring-1 segments). The segments keep their size, so a
    gap widens the mirror by about ``6 * segment_gap``; without gaps the circumscribed diameter is
    10.95 m;
    with the paper's 10 m grid the outer corners are clipped by the grid edge (the DM and the KL
    basis are defined on that 10 m grid).

    Parameters
    ----------
    resolution : int
        Pixels across the grid.
    grid_diameter : float
        Width of the simulated grid [m]; pixel ``dx = grid_diameter / resolution``.
    segment_gap : float
        Gap between neighbouring segments [m] (Keck: ~3 mm; 0 for a gapless mirror).
    obstruction_diameter : float
        Central obscuration diameter [m].
    spider_width : float
        Spider arm width [m]; 0 for no spiders.
    supersampling : int
        Sub-samples per pixel and axis for the anti-aliasing; 1 gives a binary pupil.

    Returns
    -------
    ndarray, shape (resolution, resolution), float64
        Amplitude transmission in [0, 1].
    """
    centres = keck_segment_centres(segment_gap)
    apothem = np.sqrt(3.0) / 2.0 * KECK_SEGMENT_CIRCUMRADIUS
    # flat-side normals of a segment (the lattice directions 0, 60, 120 degrees)
    normals = np.array([[np.cos(a), np.sin(a)] for a in np.deg2rad([0.0, 60.0, 120.0])])
    r_obs = obstruction_diameter / 2.0
    spider_angle = np.deg2rad(30.0)
    # nearest candidate segments only: a point can only be inside a segment within one circumradius
    reach = KECK_SEGMENT_CIRCUMRADIUS

    def aperture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        inside = np.zeros(np.shape(x), dtype=bool)
        for cx, cy in centres:
            dx, dy = x - cx, y - cy
            near = (np.abs(dx) <= reach) & (np.abs(dy) <= reach)
            if not near.any():
                continue
            px, py = dx[near], dy[near]
            hex_dist = np.max(np.abs(px[:, None] * normals[:, 0] + py[:, None] * normals[:, 1]), axis=1)
            inside[near] |= hex_dist <= apothem
        inside &= x * x + y * y >= r_obs**2
        if spider_width > 0:
            inside &= ~_spider_blocked(x, y, 6, spider_width, spider_angle)
        return inside

    return _sample(aperture, resolution, grid_diameter, supersampling)


def keck_segment_labels(
    resolution: int,
    grid_diameter: float = 10.0,
    *,
    segment_gap: float = 0.0,
    pupil: np.ndarray | None = None,
) -> np.ndarray:
    """Index of the Keck segment each pixel belongs to, -1 where the pupil is closed.

    A pixel belongs to the segment whose hexagon contains its centre (the nearest in hexagonal
    distance, so a pixel centre on a seam goes to one of its two segments); segments are
    numbered as :func:`keck_segment_centres`. Pixels where ``pupil`` (default
    :func:`keck_pupil` with the same arguments) is zero get -1.

    Returns
    -------
    ndarray of int, shape (resolution, resolution)
    """
    centres = keck_segment_centres(segment_gap)
    dx = grid_diameter / resolution
    x = centred_coordinates(resolution, dx)
    xx, yy = np.meshgrid(x, x)  # axis 0 is y, axis 1 is x
    normals = np.array([[np.cos(a), np.sin(a)] for a in np.deg2rad([0.0, 60.0, 120.0])])
    rel_x = xx[None] - centres[:, 0, None, None]
    rel_y = yy[None] - centres[:, 1, None, None]
    hex_dist = np.max(np.abs(rel_x[..., None] * normals[:, 0] + rel_y[..., None] * normals[:, 1]), axis=-1)  # (36, N, N)
    labels = np.argmin(hex_dist, axis=0)
    inside = np.min(hex_dist, axis=0) <= np.sqrt(3.0) / 2.0 * KECK_SEGMENT_CIRCUMRADIUS + segment_gap / 2
    if pupil is None:
        pupil = keck_pupil(resolution, grid_diameter, segment_gap=segment_gap)
    return np.where(inside & (pupil > 0), labels, -1)


def pupil_from_config(telescope: TelescopeConfig) -> np.ndarray:
    """Pupil of a :class:`~polypwfs.config.TelescopeConfig`, shape (resolution, resolution).

    ``pupil="circular"`` uses the diameter, obstruction and spider fields; ``pupil="keck"`` uses
    the Keck geometry (the obstruction and spider fields of the configuration are not used) on a
    grid ``telescope.diameter`` wide.
    """
    if telescope.pupil == "keck":
        return keck_pupil(telescope.resolution, telescope.diameter)
    return circular_pupil(
        telescope.resolution,
        telescope.diameter,
        telescope.obstruction_diameter,
        telescope.n_spiders,
        telescope.spider_width,
        telescope.spider_angle,
    )
