"""Where to look for LEDs in a frame (used by :mod:`vlp_sim.vlp.detection`, DESIGN.md section 6, step 1).

A module of its own so that :mod:`vlp_sim.vlp.detection` keeps to measuring LEDs: this
one validates the frame, reads it only where needed, finds candidate regions on a
reduced copy and votes on the readout direction.

- :class:`Frame` holds the caller's array as it is (grey or BGR/BGRA, uint8,
  uint16, float): grey crops are converted on demand, so a 33.6 MP colour photo is
  never converted to grey as a whole.
- :meth:`Frame.reduced` averages it down by ``s`` (a power of two) with successive
  rounded 2x2 means (OpenCV's ``cv2.resize`` at exactly half size, where one direct 4x
  or 8x area resize costs 1.2-5 threshold passes; for 8-bit grey frames two or three
  levels at once on 64-bit words, :func:`vlp_sim.vlp.frame_kernels.halve_u8`, the same
  bits in about one read of the frame), and converts only the reduced copy to grey.
  Averaging, not sampling: stripes of any period average to their duty times the
  LED's level instead of aliasing away.
- :func:`find_blobs` lists the connected regions of the reduced copy above a
  threshold (outer contours, as ``cv2.findContours`` lists them:
  :func:`vlp_sim.vlp.frame_kernels.external_blobs`), as boxes in full-resolution
  pixels.
- :func:`vote_axis` finds the readout direction from the stripes: within the
  brightest blobs, the summed absolute differences between neighbouring pixels
  along v and along u (:func:`vlp_sim.vlp.envelope.axis_gradients`), and where they
  do not favour one direction by :data:`AXIS_DECISIVE`, the total variation of the
  line sums along v against that of the column sums along u
  (:func:`vlp_sim.vlp.envelope.axis_variation`: sums average out the pixel noise
  that drowns the stripes of a dim lamp in neighbour differences). Stripes lie across
  the rolling axis, so a striped LED varies far more along it; round unstriped
  lights vote about equally both ways, and each blob's vote is weighted by its
  peak level so that the lamps, not the dimly lit room, decide. The stripe
  direction must win by a factor :data:`AXIS_MARGIN`, else the answer is "rows".
- :func:`split_large` replaces a candidate region over 1 MP (a lit ceiling, a
  window, a beam, or a very large luminaire) by its compact bright cores, so that
  lit surfaces are not analysed at full resolution.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from ..errors import VlpSimError
from . import frame_kernels
from .envelope import MAX_ASPECT, axis_gradients, axis_variation

__all__ = ["Frame", "find_blobs", "vote_axis", "reduction_factor", "split_large", "noise_threshold",
           "reduced_threshold", "MAX_BLOBS", "VOTE_BLOBS"]

#: A vote needs the stripe direction to dominate by this factor; else "rows".
AXIS_MARGIN = 1.3
#: A blob whose neighbour differences favour one direction by this factor votes with
#: them; else with the variation of its line and column sums.
AXIS_DECISIVE = 2.0
#: Most candidate regions kept from the reduced frame (docs/design.md section 15):
#: the development photos have 4-35, a frame of hundreds is texture or a hostile input.
MAX_BLOBS = 128
#: The brightest blobs that vote on the readout direction (:func:`vote_axis`).
VOTE_BLOBS = 8


class Frame:
    """A validated frame, read lazily.

    Parameters
    ----------
    image : ndarray
        Grey (H x W), H x W x 1, BGR (H x W x 3) or BGRA (H x W x 4); uint8, uint16,
        float32 or float64 (floats scaled to [0, 1]).

    Attributes
    ----------
    H, W : int
        Frame size (px).
    full : float
        Full scale: 255, the smallest of 2^{8,10,12,14,16} - 1 holding a uint16
        frame's maximum, or 1.0 for floats.
    colour : bool
        Whether the frame has colour channels (BGR order, alpha ignored).

    Raises
    ------
    VlpSimError
        Not an array, empty, wrong number of dimensions or channels, unsupported
        dtype, non-finite float values.
    """

    def __init__(self, image):
        if not isinstance(image, np.ndarray):
            raise VlpSimError(f"detect_leds: image must be a numpy array, got {type(image).__name__}")
        if image.size == 0:
            raise VlpSimError(f"detect_leds: image is empty (shape {image.shape})")
        if image.ndim not in (2, 3):
            raise VlpSimError(f"detect_leds: image must be 2-D (grey) or 3-D (H x W x 3 BGR), got shape {image.shape}")
        if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
            raise VlpSimError(f"detect_leds: a 3-D image needs 1, 3 (BGR) or 4 (BGRA) channels, got {image.shape[2]}")
        dt = image.dtype
        if dt not in (np.uint8, np.uint16, np.float32, np.float64):
            raise VlpSimError(f"detect_leds: unsupported dtype {dt} (use uint8, uint16, float32 or float64)")
        img = image
        if dt.kind == "f":
            if not np.isfinite(img).all():
                raise VlpSimError("detect_leds: float image contains NaN or infinite values")
            if dt == np.float64:
                img = img.astype(np.float32)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[:, :, :3]
        if img.ndim == 2 and img.strides[1] != img.itemsize:
            # cv2 needs each line contiguous (a column-strided view would be rejected).
            img = np.ascontiguousarray(img)
        if img.ndim == 3 and (img.strides[2] != img.itemsize or img.strides[1] != 3 * img.itemsize):
            img = np.ascontiguousarray(img)
        self.img = img
        self.colour = img.ndim == 3
        self.H, self.W = img.shape[:2]
        if img.dtype == np.uint8:
            self.full = 255.0
        elif img.dtype == np.uint16:
            # 16-bit containers often hold 10/12/14-bit codes: take the smallest usual
            # ADC depth that holds the frame's maximum, so noise floors scale with it.
            m = float(img.max())
            self.full = next(float(2 ** b - 1) for b in (8, 10, 12, 14, 16) if m <= 2 ** b - 1)
        else:
            self.full = 1.0

    def _grey(self, a: np.ndarray) -> np.ndarray:
        if a.ndim == 2:
            return a
        return cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY)

    def sample_step(self, n: int = 2000) -> int:
        """Grid step (px) of :meth:`sample`."""
        return max(1, int(math.sqrt(self.H * self.W / float(n))))

    def sample(self, n: int = 2000) -> np.ndarray:
        """About ``n`` grey pixels on a regular grid (for noise statistics)."""
        step = self.sample_step(n)
        return self._grey(self.img[::step, ::step])

    def crop_grey(self, v0: int, v1: int, u0: int, u1: int, native: bool = False) -> np.ndarray:
        """Grey copy of rows v0:v1, columns u0:u1 (image units): float32, or the frame's
        own dtype when ``native`` (a view for grey frames)."""
        g = self._grey(self.img[v0:v1, u0:u1])
        return g if native else g.astype(np.float32)

    def crop(self, v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
        """The frame's own pixels (grey or BGR) of rows v0:v1, columns u0:u1, as float32."""
        return self.img[v0:v1, u0:u1].astype(np.float32)

    def reduced(self, s: int) -> np.ndarray:
        """Grey copy averaged down by ``s`` (a power of two; 1 = the grey frame itself)."""
        a = self.img
        n = 3 if s >= 8 else 2
        if s >= 4 and frame_kernels.swar_ok(a, n):
            # Two or three levels in one read of the frame (same bits as the cascade below).
            a = frame_kernels.halve_u8(a, n)
            s >>= n
        # At exactly half size OpenCV's 8-bit bilinear resize weighs each 2 x 2 block
        # 1/4 in 11-bit fixed point: (sum + 2) >> 2, the area average bit for bit, and
        # about a fifth faster on grey frames (not so for 16-bit and float, which keep
        # INTER_AREA).
        interp = cv2.INTER_LINEAR if a.dtype == np.uint8 else cv2.INTER_AREA
        while s > 1 and a.shape[0] >= 2 and a.shape[1] >= 2:
            h, w = a.shape[0] // 2, a.shape[1] // 2
            a = cv2.resize(a[:2 * h, :2 * w], (w, h), interpolation=interp)
            s //= 2
        return self._grey(a)


def reduction_factor(H: int, W: int, d_min: float) -> int:
    """Power of two by which to reduce an H x W frame for the search.

    Small frames (under 0.25 MP) are searched as they are; larger ones are reduced
    while the reduced copy keeps at least 0.04 MP and an LED of the smallest diameter
    (at least 10 px) still spans 1.25 reduced pixels: averaged over its block, even at
    a duty of 0.2 it stays far above the search threshold unless it is itself near it.
    """
    if H * W < 250_000:
        return 1
    s = 1
    d = max(float(d_min), 10.0)
    while s < 16 and H * W / (4 * s * s) >= 40_000 and d / (2 * s) >= 1.25:
        s *= 2
    return s


def noise_threshold(frame: "Frame", peak: float):
    """Background level, noise sigma, candidate threshold and least LED level (image units)
    from a sparse grey sample of ``frame`` (:meth:`Frame.sample`) and the reduced frame's
    ``peak``."""
    full = frame.full
    if frame.img.ndim == 2 and frame.img.dtype == np.uint8:
        # The same order statistics, from a histogram (8-bit values).
        p5, p30, p50, p75, p90 = frame_kernels.sample_levels(frame.img, frame.sample_step()).tolist()
    else:
        s = frame.sample().ravel()
        n = s.size
        k5, k30, k50, k75, k90 = (int(q * (n - 1)) for q in (0.05, 0.30, 0.50, 0.75, 0.90))
        part = np.partition(s, (k5, k30, k50, k75, k90))
        p5, p30, p50, p75, p90 = (float(part[k]) for k in (k5, k30, k50, k75, k90))
    # A low percentile, not the median: a large LED may cover most of a small frame.
    bg = p30
    sigma = (p30 - p5) / 1.12
    # An ISP's output (black level clipped, a tone curve steep in the shadows) hides
    # the lower half of the noise and stretches the upper into a long tail: the
    # spreads above the median, as a Gaussian's, count too, but never more than
    # puts the threshold at a third of the frame's peak (LEDs covering a tenth of a
    # small frame reach its upper percentiles).
    upper = max((p75 - p50) / 0.674, (p90 - p50) / 1.2816)
    sigma = max(sigma, min(upper, (peak - bg) / 24.0))
    floor = 0.04 * full
    return bg, sigma, bg + max(8.0 * sigma, floor), floor


def reduced_threshold(R: np.ndarray, peak: float) -> float:
    """Least search threshold on the reduced copy ``R`` (image units; ``peak``: its maximum): its darkest
    tenth, ``p10``, plus 7 of its own noise sigmas, at most a third of the way to its
    peak. The sigma is that of neighbour differences along its lines (1.4826 times
    their median absolute value, over sqrt 2): smooth gradients, lit walls and the
    LEDs themselves leave the median difference alone.

    Noise clipped at black (a dark room at high gain: half the background pixels read
    0) fools the full-resolution estimate: its low percentiles are 0, its upper spread
    is capped by the peak, and the averaged background of the reduced copy sits well
    above the full-resolution one. Thousands of noise blobs then pass the search and
    the work cap drops the LEDs. The reduced copy's own statistics are those of what
    is thresholded. A frame without such noise keeps its threshold (this floor lies
    below it).
    """
    # ~2000 pixels on evenly spaced whole lines (differences need neighbours).
    step = max(1, -(-R.shape[0] * R.shape[1] // 2048))
    if R.dtype == np.uint8:
        # The same order statistics, from histograms (8-bit values and differences).
        p10, dmed = frame_kernels.reduced_levels(R, step)
        sigma = 1.4826 * dmed / math.sqrt(2.0) if dmed >= 0 else 0.0
        return min(p10 + 7.0 * sigma, p10 + (peak - p10) / 3.0)
    rows = R[step // 2::step].astype(np.float32)
    # (Sorting ~2000 float32 values is faster than np.partition, which slows down on
    # the many equal values of a dark background.)
    d = np.sort(np.abs(rows[:, 1:] - rows[:, :-1]).ravel())
    lev = np.sort(rows.ravel())
    p10 = float(lev[int(0.10 * (lev.size - 1))])
    sigma = 1.4826 * float(d[d.size // 2]) / math.sqrt(2.0) if d.size else 0.0
    return min(p10 + 7.0 * sigma, p10 + (peak - p10) / 3.0)


def find_blobs(R: np.ndarray, thr: float, s: int, H: int, W: int, max_blobs: int = MAX_BLOBS,
               counts: dict | None = None) -> list:
    """Connected regions of the reduced frame above ``thr``.

    Parameters
    ----------
    max_blobs : int
        Most regions returned: beyond it the smallest outlines (fewest contour points)
        are dropped first, down to twice the cap, then the dimmest.
    counts : dict, optional
        Receives ``"blobs"``: the number of regions found before the cap.

    Returns
    -------
    list of (v0, v1, u0, u1, peak, rbox)
        Boxes in full-resolution pixels (half-open, clipped to the frame), each
        padded by one reduced pixel (regions that close are joined later, with the
        bands of one LED), the region's peak in ``R`` (image units) and its
        box in ``R`` (x, y, w, h).
    """
    # Integer pixels: above thr is above floor(thr), as cv2.threshold / cv2.compare
    # take it; float32 pixels are compared with thr rounded to float32, as cv2.compare does
    # (native_threshold).
    t = frame_kernels.native_threshold(R, thr)
    n, bx, by, bw, bh, pk = frame_kernels.external_blobs(R, t)
    if counts is not None:
        counts["blobs"] = n
    if n <= 2 * max_blobs:
        # The regions, boxes and peaks that findContours, boundingRect and minMaxLoc
        # below give, in one call.
        return _padded(zip(bx.tolist(), by.tolist(), bw.tolist(), bh.tolist()), pk.tolist(), s, H, W, max_blobs)
    # Too many regions: the contours' lengths decide which are kept.
    if R.dtype == np.uint8:
        mask = cv2.threshold(R, math.floor(thr), 255, cv2.THRESH_BINARY)[1]
    else:
        mask = cv2.compare(R, float(thr), cv2.CMP_GT)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if len(contours) > 2 * max_blobs:
        size = np.fromiter((len(c) for c in contours), np.int64, len(contours))
        keep = np.sort(np.argpartition(-size, 2 * max_blobs)[:2 * max_blobs])
        contours = [contours[i] for i in keep.tolist()]
    rects = [cv2.boundingRect(c) for c in contours]
    return _padded(rects, [cv2.minMaxLoc(R[y:y + h, x:x + w])[1] for x, y, w, h in rects], s, H, W, max_blobs)


def _padded(rects, peaks, s, H, W, max_blobs):
    """:func:`find_blobs`' records from boxes (x, y, w, h) in the reduced frame and their peaks."""
    out = []
    for (x, y, w, h), p in zip(rects, peaks):
        v0, v1 = (y - 1) * s, (y + h + 1) * s
        u0, u1 = (x - 1) * s, (x + w + 1) * s
        out.append((v0 if v0 > 0 else 0, v1 if v1 < H else H, u0 if u0 > 0 else 0, u1 if u1 < W else W,
                    p, (x, y, w, h)))
    if len(out) > max_blobs:
        out.sort(key=lambda b: -b[4])
        out = out[:max_blobs]
    return out


def vote_axis(frame: Frame, blobs: list, bg: float, k: int = VOTE_BLOBS) -> str:
    """Readout direction from the stripes of the ``k`` brightest blobs (module docstring).

    Blobs dimmer than a quarter of the brightest (above the background) do not vote.
    """
    if not blobs:
        return "rows"
    gv_t = gu_t = 0.0
    top = sorted(blobs, key=lambda b: -b[4])[:k]
    for v0, v1, u0, u1, peak, _ in top:
        if v1 - v0 < 3 or u1 - u0 < 3 or peak - bg < 0.25 * (top[0][4] - bg):
            continue
        crop = frame.crop_grey(v0, v1, u0, u1, native=True)
        gv, gu = axis_gradients(crop)
        if max(gv, gu) < AXIS_DECISIVE * min(gv, gu):
            # Not clearly striped by neighbour differences: noise may hide the stripes
            # there; line and column sums average it out (three times the cost).
            gv, gu = axis_variation(crop)
        tot = gv + gu
        if tot <= 0:
            continue
        w = max(peak - bg, 0.0)
        gv_t += w * gv / tot
        gu_t += w * gu / tot
    if gu_t > AXIS_MARGIN * gv_t:
        return "columns"
    return "rows"


def split_large(R: np.ndarray, box: tuple, bg: float, thr: float, s: int, roll_rows: bool, max_gap: int,
                max_cores: int = 8) -> list:
    """The compact bright cores of a large candidate region, as boxes to analyse instead of it.

    A large region (a large luminaire, or lit structure such as a ceiling, a window or
    a beam, with or without luminaires on it) is not analysed at full resolution as a
    whole. On ``R`` over the region, with the stripes filled (a grey closing along the
    rolling axis over ``max_gap`` lines), the brightest remaining peak's component
    above half of it is a *core*; with its box blanked (plus two reduced pixels), the
    region is searched again for the next peak, down to a fifth of the first (at most ``max_cores``). Cores that
    are compact (axes within 1:4, filling 30 % of their box) are kept, padded by their
    size (at most ``max_gap`` lines) for the glow; elongated or ragged ones (beams,
    edges, texture) are dropped.

    Parameters
    ----------
    box : (r0, r1, c0, c1)
        The region in the rolling frame (full-resolution px).

    Returns
    -------
    list of (r0, r1, c0, c1)
        Rolling-frame boxes (full-resolution px), not clipped.
    """
    r0, r1, c0, c1 = box
    # Into R's (x, y) = image (u, v) / s.
    v0, v1, u0, u1 = (r0, r1, c0, c1) if roll_rows else (c0, c1, r0, r1)
    x, y = u0 // s, v0 // s
    w, h = max(-(-u1 // s) - x, 1), max(-(-v1 // s) - y, 1)
    k = max(int(math.ceil(max_gap / s)) + 1, 1)
    kernel = np.ones((k, 1) if roll_rows else (1, k), np.uint8)
    raw = np.ascontiguousarray(R[y:y + h, x:x + w], dtype=np.float32)
    sub = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, kernel)
    h, w = sub.shape
    free = np.full(sub.shape, 255, np.uint8)
    first = None
    pad_max = max(int(math.ceil(max_gap / s)), 4)
    out = []
    for _ in range(max_cores):
        _, pk, _, (px, py) = cv2.minMaxLoc(sub, free)
        if not pk > thr or (first is not None and pk - bg < 0.2 * (first - bg)):
            break
        if first is None:
            first = pk
        fill = np.zeros((h + 2, w + 2), np.uint8)
        np.invert(free, out=fill[1:-1, 1:-1])   # free is 0 or 255: blanked pixels are barriers
        _, _, _, (cx, cy, cw, ch) = cv2.floodFill(
            sub, fill, (px, py), 0, loDiff=0.5 * (pk - bg), upDiff=1e30,
            flags=8 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (2 << 8))
        core = fill[1 + cy:1 + cy + ch, 1 + cx:1 + cx + cw] == 2
        free[max(cy - 2, 0):cy + ch + 2, max(cx - 2, 0):cx + cw + 2] = 0
        # Judge the core by its own bright pixels, not by what the stripe fill
        # bridged: a fill between two luminaires along the rolling axis is dark in R.
        by, bx = np.nonzero(core & (raw[cy:cy + ch, cx:cx + cw] > bg + 0.5 * (pk - bg)))
        if by.size == 0:
            continue
        cx, cy = cx + int(bx.min()), cy + int(by.min())
        cw, ch = int(bx.max() - bx.min()) + 1, int(by.max() - by.min()) + 1
        if max(cw, ch) > MAX_ASPECT * min(cw, ch):
            continue
        pad = min(max(cw, ch), pad_max)
        gu0, gu1 = (x + cx - pad) * s, (x + cx + cw + pad) * s
        gv0, gv1 = (y + cy - pad) * s, (y + cy + ch + pad) * s
        out.append((gv0, gv1, gu0, gu1) if roll_rows else (gu0, gu1, gv0, gv1))
    return out
