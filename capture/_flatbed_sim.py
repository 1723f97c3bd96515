"""A simulated flatbed scanner: four rotated scans of a coin-like relief with ground truth.

The scanner's lamp is a long linear source parallel to the scan line, shining at the angle
``alpha`` to the platen. Integrated along an infinitely long line, Lambert's cosine law
leaves only the component of the normal in the plane perpendicular to the lamp: the lamp
acts as one directional light ``(cos(alpha) cos(phi), cos(alpha) sin(phi), sin(alpha))``
(``phi`` is the lamp's azimuth in the image), which is the model of Pan and Skala. The
object sits in a clamp that also carries a printed checkerboard; the clamp is turned by
about 0, 90, 180 and 270 degrees (never exactly) and shifted a little between scans.

Coordinates: pixel coordinates are (column, row) with pixel centres at integers; the
geometric frame has x to the image's right, y up (y = -row) and z toward the scanner's
sensor (out of the glass). Heights are in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["SimulatedFlatbed", "simulate_flatbed"]


@dataclass(frozen=True)
class SimulatedFlatbed:
    """Four simulated scans and their ground truth.

    Attributes
    ----------
    scans : ndarray of shape (4, H, W)
        The raw (unregistered) scans, float32 intensities in [0, 1].
    normals : ndarray of shape (H, W, 3)
        Ground-truth unit normals in the first scan's frame (x right, y up, z toward
        the sensor).
    height : ndarray of shape (H, W)
        Ground-truth height in pixels in the first scan's frame.
    albedo : ndarray of shape (H, W)
        Ground-truth albedo in the first scan's frame.
    object_mask : ndarray of shape (H, W)
        True on the coin (the relief) in the first scan's frame.
    board_mask : ndarray of shape (H, W)
        True on the printed checkerboard in the first scan's frame.
    rotations_deg : ndarray of shape (4,)
        The turn of the clamp from the first scan to scan k, counterclockwise in the
        x-right, y-up frame (degrees); ``rotations_deg[0] == 0``.
    transforms : ndarray of shape (4, 2, 3)
        Affine maps ``[A | b]`` taking pixel coordinates (column, row) of scan k to those
        of the first scan: ``u0 = A @ uk + b``.
    alpha_deg, light_azimuth_deg : float
        The lamp's elevation above the platen and its azimuth in the image (x-right,
        y-up frame, degrees).
    noise : float
        Standard deviation of the additive Gaussian noise (intensity units).
    pattern_size : tuple of int
        Inner corners of the checkerboard, (columns, rows).
    square_px : float
        Side of one checkerboard square in pixels.
    """

    scans: np.ndarray
    normals: np.ndarray
    height: np.ndarray
    albedo: np.ndarray
    object_mask: np.ndarray
    board_mask: np.ndarray
    rotations_deg: np.ndarray
    transforms: np.ndarray
    alpha_deg: float
    light_azimuth_deg: float
    noise: float
    pattern_size: tuple[int, int]
    square_px: float
    meta: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# The relief: a sum of smooth parts with analytic heights and gradients (in the xy frame).


def _smoothstep_disk(r, radius, width):
    """1 inside ``radius``, 0 outside, a tanh edge of ``width``; returns (value, d/dr)."""
    t = np.tanh((r - radius) / width)
    return 0.5 * (1.0 - t), -0.5 * (1.0 - t * t) / width


def _gauss(d2, sigma):
    return np.exp(-d2 / (2.0 * sigma * sigma))


class _Relief:
    """A coin: raised disk with a rim, a domed field, an embossed face and engraved lines."""

    def __init__(self, centre, radius, rng):
        self.cx, self.cy = centre
        self.R = float(radius)
        R = self.R
        self.edge_w = 0.012 * R
        self.h_disk = 0.05 * R
        self.h_rim = 0.018 * R
        self.s_rim = 0.025 * R
        self.r_rim = 0.93 * R
        self.h_dome = 0.035 * R
        self.s_dome = 0.45 * R
        # embossed face (Gaussian blobs: +height bumps, -height dimples), in units of R
        jitter = rng.uniform(-0.02, 0.02, size=(6, 2))
        self.blobs = [
            # (x, y, sigma, height) relative to the centre, all * R
            (-0.22 + jitter[0, 0], 0.18 + jitter[0, 1], 0.07, -0.022),  # eyes (dimples)
            (0.22 + jitter[1, 0], 0.18 + jitter[1, 1], 0.07, -0.022),
            (0.0 + jitter[2, 0], -0.02 + jitter[2, 1], 0.06, 0.03),  # nose
            (-0.45 + jitter[3, 0], 0.0 + jitter[3, 1], 0.08, 0.012),  # cheeks
            (0.45 + jitter[4, 0], 0.0 + jitter[4, 1], 0.08, 0.012),
        ]
        # engraved lines: segments with a Gaussian groove profile
        a = np.deg2rad(rng.uniform(0, 360))
        tips = []
        for k in range(10):  # a five-pointed star outline: outer and inner vertices in turn
            rad = 0.7 if k % 2 == 0 else 0.3
            t = a + np.pi * k / 5
            tips.append((rad * np.cos(t), rad * np.sin(t)))
        star = [(*tips[k], *tips[(k + 1) % 10]) for k in range(10)]
        mouth = [(-0.25, -0.32, 0.0, -0.40), (0.0, -0.40, 0.25, -0.32)]
        self.segments = np.array(star + mouth, dtype=float)  # * R
        self.groove_depth = np.array([0.012] * 10 + [0.02] * 2)  # * R
        self.groove_sigma = np.array([0.012] * 10 + [0.018] * 2)  # * R

    def evaluate(self, x, y):
        """Height and gradient (h, dh/dx, dh/dy) at xy points relative to the image."""
        R = self.R
        X = x - self.cx
        Y = y - self.cy
        r2 = X * X + Y * Y
        r = np.sqrt(r2)
        rs = np.maximum(r, 1e-12)
        # body: raised disk with a soft edge
        s, ds = _smoothstep_disk(r, R, self.edge_w)
        h = self.h_disk * s
        dhdr = self.h_disk * ds
        # rim
        g = _gauss((r - self.r_rim) ** 2, self.s_rim)
        h += self.h_rim * g
        dhdr += self.h_rim * g * (-(r - self.r_rim) / self.s_rim**2)
        gx = dhdr * X / rs
        gy = dhdr * Y / rs
        # dome and face, multiplied by the disk indicator so that the field ends at the edge
        inner = self.h_dome * _gauss(r2, self.s_dome)
        ix = inner * (-X / self.s_dome**2)
        iy = inner * (-Y / self.s_dome**2)
        for bx, by, bs, bh in self.blobs:
            dx = X - bx * R
            dy = Y - by * R
            sg = bs * R
            v = bh * R * _gauss(dx * dx + dy * dy, sg)
            inner = inner + v
            ix = ix + v * (-dx / sg**2)
            iy = iy + v * (-dy / sg**2)
        for (x0, y0, x1, y1), depth, sig in zip(
            self.segments, self.groove_depth, self.groove_sigma, strict=True
        ):
            ax, ay = x0 * R, y0 * R
            ex, ey = (x1 - x0) * R, (y1 - y0) * R
            L2 = ex * ex + ey * ey
            t = np.clip(((X - ax) * ex + (Y - ay) * ey) / L2, 0.0, 1.0)
            dx = X - (ax + t * ex)
            dy = Y - (ay + t * ey)
            sg = sig * R
            v = -depth * R * _gauss(dx * dx + dy * dy, sg)
            inner = inner + v
            ix = ix + v * (-dx / sg**2)
            iy = iy + v * (-dy / sg**2)
        # the inner relief lives on the disk: multiply by the disk's step
        h = h + inner * s
        gx = gx + ix * s + inner * ds * X / rs
        gy = gy + iy * s + inner * ds * Y / rs
        return h, gx, gy

    def albedo(self, x, y):
        X = (x - self.cx) / self.R
        Y = (y - self.cy) / self.R
        tarnish = 0.06 * np.sin(3.1 * X + 1.3) * np.cos(2.3 * Y - 0.4)
        return 0.62 + tarnish

    def inside(self, x, y, margin=0.0):
        return np.hypot(x - self.cx, y - self.cy) <= self.R + margin


# ---------------------------------------------------------------------------------------


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _board_value(bx, by, cols, rows):
    """Checkerboard reflectance at board coordinates (in squares); NaN off the board.

    The board has ``cols + 1`` by ``rows + 1`` squares; the square at the origin is dark.
    A white margin of one square surrounds it (the quiet zone the detectors need).
    """
    ix = np.floor(bx)
    iy = np.floor(by)
    on = (bx >= 0) & (bx < cols + 1) & (by >= 0) & (by < rows + 1)
    dark = ((ix + iy) % 2) == 0
    val = np.where(dark, 0.06, 0.88)
    margin = (bx >= -1) & (bx < cols + 2) & (by >= -1) & (by < rows + 2)
    out = np.full(bx.shape, np.nan)
    out[margin] = 0.88
    out[on] = val[on]
    return out


_PLATE_ALBEDO = 0.80  # the clamp's plate around the coin and the board


@dataclass(frozen=True, eq=False)
class _Clamp:
    """The clamp in the first scan's xy frame: its board, its coin and its four turns.

    Attributes
    ----------
    centre : ndarray of shape (2,)
        The turn centre (xy).
    board_origin : ndarray of shape (2,)
        The board's bottom-left corner (xy).
    square : float
        Side of one board square in pixels.
    pattern_size : tuple of int
        Inner corners of the board, (columns, rows).
    relief : _Relief
        The coin.
    thetas : ndarray of shape (4,)
        Counterclockwise turn from the first scan to scan k (radians).
    shifts : ndarray of shape (4, 2)
        Shift (xy) of the clamp in scan k.
    """

    centre: np.ndarray
    board_origin: np.ndarray
    square: float
    pattern_size: tuple[int, int]
    relief: _Relief
    thetas: np.ndarray
    shifts: np.ndarray

    @classmethod
    def laid_out(cls, shape, pattern_size, rng, max_angle_jitter_deg, max_shift_px) -> _Clamp:
        """The clamp filling a scan window of ``shape``, with random turns and shifts.

        The turn centre is near the image centre; the board lies along the top edge of
        the central square and the coin below it, so that every part stays in the window
        after the turns. ``rng`` draws the coin's details, then the turns, then the
        shifts.
        """
        H, W = shape
        cols, rows = pattern_size
        side = min(H, W)
        centre = np.array([(W - 1) / 2.0, -(H - 1) / 2.0])
        half = side / 2.0
        square = 0.62 * side / (cols + 3)  # board plus its white margin: 62 % of the side
        board_w = (cols + 1) * square
        board_h = (rows + 1) * square
        board_origin = centre + np.array([-board_w / 2.0, half - 0.06 * side - board_h])
        coin_top = board_origin[1] - 1.6 * square
        coin_radius = 0.5 * (coin_top - (centre[1] - half + 0.06 * side))
        coin_radius = min(coin_radius, 0.42 * side)
        coin_centre = np.array([centre[0], coin_top - coin_radius])
        relief = _Relief(coin_centre, coin_radius, rng)
        jitter = rng.uniform(-max_angle_jitter_deg, max_angle_jitter_deg, 3)
        thetas = np.deg2rad(np.array([0.0, 90.0, 180.0, 270.0]) + np.concatenate([[0.0], jitter]))
        shifts = np.vstack([[0.0, 0.0], rng.uniform(-max_shift_px, max_shift_px, size=(3, 2))])
        return cls(centre, board_origin, square, (cols, rows), relief, thetas, shifts)

    def to_object(self, xk, yk, k):
        """xy points of scan k -> xy points of the object in the first scan's frame."""
        rinv = _rot(-self.thetas[k])
        dx = xk - self.centre[0] - self.shifts[k, 0]
        dy = yk - self.centre[1] - self.shifts[k, 1]
        return (
            rinv[0, 0] * dx + rinv[0, 1] * dy + self.centre[0],
            rinv[1, 0] * dx + rinv[1, 1] * dy + self.centre[1],
        )

    def board_value(self, ox, oy):
        """The board's reflectance at object xy points (NaN off the board)."""
        bx, by = self.board_coords(ox, oy)
        return _board_value(bx, by, *self.pattern_size)

    def board_coords(self, ox, oy):
        """Object xy points in board units (squares from the board's origin)."""
        return (ox - self.board_origin[0]) / self.square, (oy - self.board_origin[1]) / self.square

    def relief_normals(self, ox, oy):
        """The coin's height and unit normal (h, nx, ny, nz) at object xy points."""
        h, gx, gy = self.relief.evaluate(ox, oy)
        nz = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
        return h, -gx * nz, -gy * nz, nz

    @property
    def relief_margin(self) -> float:
        """How far beyond the coin's radius its soft edge is evaluated (pixels)."""
        return 6 * self.relief.edge_w

    def fill_truth(self, px, py, truth: dict) -> None:
        """Write the ground truth at xy points of the first scan into ``truth``'s arrays.

        ``truth`` holds views of ``normals``, ``height``, ``albedo``, ``object_mask`` and
        ``board_mask`` of the points' shape; off the coin they are left as they are.
        """
        near_coin = self.relief.inside(px, py, margin=self.relief_margin)
        if near_coin.any():
            h, nx, ny, nz = self.relief_normals(px[near_coin], py[near_coin])
            truth["height"][near_coin] = h
            truth["normals"][near_coin] = np.stack([nx, ny, nz], axis=-1)
            truth["albedo"][near_coin] = self.relief.albedo(px[near_coin], py[near_coin])
        truth["object_mask"][...] = self.relief.inside(px, py)
        truth["board_mask"][...] = np.isfinite(self.board_value(px, py))

    def scan(self, px, py, r0, k, light, n_sub):
        """Noise-free intensities of scan k at its xy points ``px, py`` (rows from ``r0``).

        The coin is point-sampled; the flat printed board is supersampled by
        ``n_sub`` x ``n_sub`` near its lines (anti-aliasing).
        """
        cols, rows = self.pattern_size
        ox, oy = self.to_object(px, py, k)
        image = np.full(px.shape, _PLATE_ALBEDO * light[2])
        near_coin = self.relief.inside(ox, oy, margin=self.relief_margin)
        if near_coin.any():
            _, nx0, ny0, nz = self.relief_normals(ox[near_coin], oy[near_coin])
            c, s = np.cos(self.thetas[k]), np.sin(self.thetas[k])
            nxk = c * nx0 - s * ny0  # the normal turned with the clamp into scan k
            nyk = s * nx0 + c * ny0
            cos = np.maximum(nxk * light[0] + nyk * light[1] + nz * light[2], 0.0)
            image[near_coin] = self.relief.albedo(ox[near_coin], oy[near_coin]) * cos
        bx, by = self.board_coords(ox, oy)
        bval = _board_value(bx, by, cols, rows)
        on = np.isfinite(bval)
        if not on.any():
            return image
        # pixels whose footprint may cross a board line (in board units, from the centre)
        edge_band = 0.75 / self.square
        edge = (np.abs(bx - np.round(bx)) < edge_band) | (np.abs(by - np.round(by)) < edge_band)
        edge &= (bx > -1 - edge_band) & (bx < cols + 2 + edge_band)
        edge &= (by > -1 - edge_band) & (by < rows + 2 + edge_band)
        val = np.where(on, bval, _PLATE_ALBEDO)
        if edge.any():
            er, ec = np.nonzero(edge)
            val[er, ec] = self._supersampled_board(er + r0, ec, k, n_sub)
        paint = on | edge
        image[paint] = val[paint] * light[2]
        return image

    def _supersampled_board(self, er, ec, k, n_sub):
        """Mean board (or plate) reflectance over the footprint of scan k's pixels (er, ec)."""
        offs = (np.arange(n_sub) + 0.5) / n_sub - 0.5
        acc = np.zeros(er.shape)
        for dr in offs:
            for dc in offs:
                v = self.board_value(*self.to_object(ec + dc, -(er + dr), k))
                acc += np.where(np.isfinite(v), v, _PLATE_ALBEDO)
        return acc / (n_sub * n_sub)

    def pixel_transforms(self) -> np.ndarray:
        """Affine maps (4, 2, 3) from pixels (column, row) of scan k to the first scan's."""
        transforms = np.zeros((4, 2, 3))
        flip = np.diag([1.0, -1.0])  # u = (col, row); xy = (col, -row)
        for k in range(4):
            rinv = _rot(-self.thetas[k])
            # xy0 = rinv (xyk - c - t) + c  ->  u0 = F xy0, xyk = F uk
            transforms[k, :, :2] = flip @ rinv @ flip
            transforms[k, :, 2] = flip @ (self.centre - rinv @ (self.centre + self.shifts[k]))
        return transforms


def simulate_flatbed(
    shape=(768, 768),
    *,
    alpha_deg: float = 40.0,
    light_azimuth_deg: float = 90.0,
    noise: float = 0.004,
    pattern_size=(9, 6),
    max_angle_jitter_deg: float = 2.5,
    max_shift_px: float | None = None,
    supersample: int = 4,
    seed: int = 0,
) -> SimulatedFlatbed:
    """Render four scans of a coin-like relief in a clamp with a printed checkerboard.

    Parameters
    ----------
    shape : tuple of int
        (H, W) of each scan in pixels; the clamp fills the scan window.
    alpha_deg : float
        Elevation of the lamp above the platen (degrees).
    light_azimuth_deg : float
        Azimuth of the lamp in the image (x right, y up; 90 = from the top of the scan).
    noise : float
        Standard deviation of additive Gaussian noise (intensity units, full scale 1).
    pattern_size : tuple of int
        Inner corners (columns, rows) of the printed checkerboard.
    max_angle_jitter_deg : float
        The turns are 90 k degrees plus a uniform error of at most this.
    max_shift_px : float, optional
        Largest shift of the clamp between scans; default 1 % of the smaller side.
    supersample : int
        Sub-samples per pixel side when rendering the checkerboard (anti-aliasing; the
        relief is point-sampled at pixel centres, so its ground truth is exact).
    seed : int
        Seed of the random turns, shifts, relief details and noise.

    Returns
    -------
    SimulatedFlatbed
    """
    H, W = (int(s) for s in shape)
    if H < 128 or W < 128:
        raise ValueError(f"shape must be at least (128, 128); got {(H, W)}")
    cols, rows = (int(v) for v in pattern_size)
    if cols < 3 or rows < 3:
        raise ValueError(f"pattern_size must have at least 3 corners each way; got {pattern_size}")
    if not 5.0 <= alpha_deg <= 85.0:
        raise ValueError(f"alpha_deg must be within [5, 85]; got {alpha_deg}")
    rng = np.random.default_rng(seed)
    if max_shift_px is None:
        max_shift_px = 0.01 * min(H, W)
    clamp = _Clamp.laid_out((H, W), (cols, rows), rng, max_angle_jitter_deg, max_shift_px)
    a = np.deg2rad(alpha_deg)
    phi = np.deg2rad(light_azimuth_deg)
    light = np.array([np.cos(a) * np.cos(phi), np.cos(a) * np.sin(phi), np.sin(a)])

    scans = np.empty((4, H, W), dtype=np.float32)
    truth = {
        "normals": np.zeros((H, W, 3)),
        "height": np.zeros((H, W)),
        "albedo": np.full((H, W), _PLATE_ALBEDO),
        "object_mask": np.zeros((H, W), dtype=bool),
        "board_mask": np.zeros((H, W), dtype=bool),
    }
    truth["normals"][..., 2] = 1.0
    band_rows = max(1, 2**19 // W)  # render in bands of rows to bound the memory
    for r0 in range(0, H, band_rows):
        r1 = min(H, r0 + band_rows)
        rr, cc = np.mgrid[r0:r1, 0:W]
        px = cc.astype(float)
        py = -rr.astype(float)
        clamp.fill_truth(px, py, {name: value[r0:r1] for name, value in truth.items()})
        for k in range(4):
            image = clamp.scan(px, py, r0, k, light, int(supersample))
            image += rng.normal(0.0, noise, size=image.shape)
            scans[k, r0:r1] = np.clip(image, 0.0, 1.0)
    return SimulatedFlatbed(
        scans=scans,
        **truth,
        rotations_deg=np.rad2deg(clamp.thetas),
        transforms=clamp.pixel_transforms(),
        alpha_deg=float(alpha_deg),
        light_azimuth_deg=float(light_azimuth_deg),
        noise=float(noise),
        pattern_size=(cols, rows),
        square_px=float(clamp.square),
        meta={"seed": int(seed), "shifts_xy": clamp.shifts, "coin_radius_px": clamp.relief.R},
    )
