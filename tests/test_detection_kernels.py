"""The compiled kernels of the detector against plain NumPy / OpenCV references.

The kernels (vlp/disc_kernels.py, vlp/profile_kernels.py) replaced NumPy code that
did the same arithmetic; these references are that arithmetic written the obvious
way, and the kernels must agree with them exactly (or to rounding where summation
order differs).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vlp_sim.vlp import disc_kernels, frame_kernels, grey_window_kernels, profile_kernels, stripes, window_kernels
from vlp_sim.vlp.candidates import Frame


@pytest.mark.parametrize("shape", [(1536, 2048), (1537, 2051), (101, 77, 3), (9, 8)])
def test_reduced_copy_is_the_area_average(shape):
    # 8-bit frames are halved with INTER_LINEAR, which must equal INTER_AREA bit for bit.
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    a = img
    for _ in range(3):
        h, w = a.shape[0] // 2, a.shape[1] // 2
        a = cv2.resize(a[:2 * h, :2 * w], (w, h), interpolation=cv2.INTER_AREA)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    assert np.array_equal(Frame(img).reduced(8), a)


@pytest.mark.parametrize("shape", [(1536, 2048), (768, 1024), (1537, 2056), (9, 8), (5, 8), (3, 24)])
def test_reduced_copy_in_words_is_the_cascade(shape):
    # frame_kernels.halve_u8 (2 or 3 levels on 64-bit words) against OpenCV's halvings,
    # for every reduction factor, on an aligned frame and on an unaligned view.
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    view = rng.integers(0, 256, (shape[0], shape[1] + 3), dtype=np.uint8)[:, 3:]
    for frame in (img, view):
        a = np.ascontiguousarray(frame)
        for s in (2, 4, 8, 16):
            if a.shape[0] < 2 or a.shape[1] < 2:
                break
            h, w = a.shape[0] // 2, a.shape[1] // 2
            a = cv2.resize(a[:2 * h, :2 * w], (w, h), interpolation=cv2.INTER_AREA)
            assert np.array_equal(Frame(frame).reduced(s), a), (shape, s)


@pytest.mark.parametrize("seed", range(3))
def test_histogram_levels_are_the_sorted_ones(seed):
    # Order statistics of 8-bit values from histograms (frame_kernels.sample_levels,
    # reduced_levels, window_levels) against np.partition / np.sort.
    rng = np.random.default_rng(seed)
    for shape in [(1536, 2048), (37, 5), (1, 9), (6, 1), (200, 300)]:
        img = (rng.integers(0, 4, shape) * rng.integers(0, 80)).astype(np.uint8) if seed == 2 else \
            rng.integers(0, 256, shape, dtype=np.uint8)
        step = Frame(img).sample_step()
        smp = img[::step, ::step].ravel()
        n = smp.size
        want = [float(np.partition(smp, int(q * (n - 1)))[int(q * (n - 1))]) for q in (0.05, 0.3, 0.5, 0.75, 0.9)]
        assert frame_kernels.sample_levels(img, step).tolist() == want
        st = max(1, -(-img.shape[0] * img.shape[1] // 2048))
        rows = img[st // 2::st].astype(np.float32)
        d = np.sort(np.abs(rows[:, 1:] - rows[:, :-1]).ravel())
        lev = np.sort(rows.ravel())
        assert frame_kernels.reduced_levels(img, st) == (float(lev[int(0.1 * (lev.size - 1))]),
                                                         float(d[d.size // 2]) if d.size else -1.0)
        if min(shape) < 2:
            continue
        for inside in [(True,) * 4, (False, True, True, False), (False,) * 4]:
            ring = np.concatenate((img[0], img[-1], img[:, 0], img[:, -1])).astype(np.float32)
            sides = [a for a, ok in zip((img[0], img[-1], img[:, 0], img[:, -1]), inside) if ok]
            inner = np.concatenate(sides).astype(np.float32) if sides else ring[:1]
            got = window_kernels.window_levels(img, -1.0, *inside)
            assert got == (float(img.max()), float(np.sort(ring)[ring.size // 2]),
                           float(np.sort(inner)[inner.size // 2]), float(np.sort(inner)[(3 * inner.size) // 4]))
        assert math.isnan(window_kernels.window_levels(img, 255.0, True, True, True, True)[1])


def _line_runs_reference(binary):
    """(line, label, first, last, count) per (component, line), by (label, line)."""
    n, lab = cv2.connectedComponentsWithAlgorithm(binary, 8, cv2.CV_32S, cv2.CCL_SPAGHETTI)
    out = []
    for k in range(1, n):
        for y in np.flatnonzero((lab == k).any(1)):
            xs = np.flatnonzero(lab[y] == k)
            out.append((y, k, xs[0], xs[-1], xs.size))
    return np.array(sorted(out, key=lambda t: (t[1], t[0])), np.int64).T


@pytest.mark.parametrize("seed", range(5))
def test_peel_labels_and_bands_as_connected_components(seed):
    # The fused peel (threshold, 8-connected labels numbered as OpenCV numbers them, runs,
    # chord ends) against cv2.connectedComponents and the bands kernel on its runs.
    rng = np.random.default_rng(seed)
    for trial in range(60):
        h, w = int(rng.integers(2, 90)), int(rng.integers(3, 90))
        roi = cv2.blur(rng.random((h, w)).astype(np.float32) * 200, (int(rng.integers(1, 6)),) * 2)
        if trial % 3 == 2:
            roi = roi.astype(np.uint8)   # 8-bit windows compare in 16-bit lanes
        level = np.float32(rng.uniform(roi.min(), roi.max()))
        use_free = trial % 2 == 1
        free = (rng.random((h, w)) > 0.2).astype(np.uint8) if use_free else np.ones((h, w), np.uint8)
        binary = (roi > level).astype(np.uint8) & free
        got_free = free.copy() if use_free else rng.integers(0, 2, (h, w), dtype=np.uint8)
        S = cv2.integral(roi, sdepth=cv2.CV_64F)
        bg = float(np.median(roi))
        status, n_px, *got = window_kernels.peel(roi, frame_kernels.native_threshold(roi, level), got_free, use_free,
                                                0, 2048, S, bg, True, False,
                                                0.5 * w, 0.5 * h, 1e9, 4)
        assert n_px == int(binary.sum())
        if n_px == 0:
            assert status == 0
            continue
        assert np.array_equal(got_free, free & (1 - binary))
        if n_px < 3:
            assert status == 4
            continue
        assert status == 3
        pts = cv2.findNonZero(binary).reshape(-1, 2)
        bx, by, bw, bh = cv2.boundingRect(pts)
        ref = _line_runs_reference(binary[by:by + bh, bx:bx + bw])
        ref[0] += by
        ref[2:4] += bx
        want = disc_kernels.bands(roi, S, bg, *ref, True, False, 0.5 * w, 0.5 * h, 1e9, 4)
        for g, r in zip(got, want):
            assert np.array_equal(g, r, equal_nan=True)


def test_peel_stops_on_few_pixels_and_on_texture():
    roi = np.zeros((40, 40), np.float32)
    roi[10, 10:14] = 100.0
    free = np.ones((40, 40), np.uint8)
    S = cv2.integral(roi, sdepth=cv2.CV_64F)
    args = (S, 0.0, True, True, 20.0, 20.0, 1e9, 4)
    assert window_kernels.peel(roi, np.float32(50), free, True, 6, 2048, *args)[:2] == (1, 4)
    assert free.all()   # nothing changed
    assert window_kernels.peel(roi, np.float32(50), free, False, 6, 2048, *args)[:2] == (1, 4)
    assert free.sum() == free.size - 4   # written whole
    free[:] = 1
    roi[::2, ::2] = 100.0   # 400 isolated pixels: more components than allowed
    assert window_kernels.peel(roi, np.float32(50), free, False, 0, 100, *args)[0] == 2


def test_circle_fits_recover_a_circle():
    t = np.linspace(0, 2 * math.pi, 50, endpoint=False)
    x, y = 12.3 + 7.5 * np.cos(t), -4.1 + 7.5 * np.sin(t)
    z = x * x + y * y
    m = np.array([x.size, x.sum(), y.sum(), (x * x).sum(), (y * y).sum(), (x * y).sum(), (z * x).sum(),
                  (z * y).sum(), z.sum(), (z * z).sum()])
    cx, cy, r, rms = disc_kernels.kasa(m)
    assert (cx, cy, r) == pytest.approx((12.3, -4.1, 7.5), abs=1e-9) and rms < 1e-6
    cx, cy, r, rms, gain = disc_kernels.refine_circle(x, y, 12.0, -4.0, 7.0, 2)
    assert (cx, cy, r) == pytest.approx((12.3, -4.1, 7.5), abs=1e-9) and rms < 1e-9
    assert gain == pytest.approx(math.sqrt(4.0 / x.size), rel=1e-6)   # sqrt(tr) of (J^T J)^-1's centre block


def _envelope_reference(p, period):
    """The stripe envelope in NumPy (before the quarter-period smoothing)."""
    n = p.size
    logp, flat = stripes._envelope_prep(p)   # log profile and ramp-free samples: NumPy already
    size = max(int(int(period) + 1) | 1, 1)
    mm = cv2.dilate(p.reshape(-1, 1), np.ones((size, 1), np.uint8)).ravel() if size > 1 else p
    bright = p > 0.3 * mm
    U = p
    for _ in range(2):
        idx = np.flatnonzero(bright)
        if idx.size == 0:
            break
        new_run = np.r_[True, idx[1:] != idx[:-1] + 1]
        starts = np.flatnonzero(new_run)
        run_of = np.cumsum(new_run) - 1
        pv = p[idx]
        rm = np.maximum.reduceat(pv, starts)[run_of]
        good = flat[idx] & (pv >= 0.5 * rm)
        knots = idx[np.where(np.maximum.reduceat(good, starts)[run_of], good, pv >= rm)]
        U = np.exp(np.interp(np.arange(n), knots, logp[knots])).astype(np.float32)
        bright = p > 0.5 * U
    return U, logp, flat, size


@pytest.mark.parametrize("seed", range(20))
def test_envelope_kernel_is_numpys(seed):
    rng = np.random.default_rng(seed)
    n, P = int(rng.integers(8, 1500)), float(rng.uniform(2.2, 120))
    x = np.arange(n)
    p = (np.exp(-((x - n / 2) / (n / 3)) ** 2) * (((x + rng.uniform(0, P)) % P) < 0.5 * P) * 150
         + rng.normal(0, 2, n)).astype(np.float32)
    ref, logp, flat, size = _envelope_reference(p, P)
    assert np.array_equal(profile_kernels.envelope_tops(p, size, logp, flat), ref)
    # And the normalised profile: float32 arithmetic as NumPy's with a Python-float floor.
    npx = rng.uniform(1, 200, n).astype(np.float32)
    U = stripes.upper_envelope(p, P)
    floor = 1e-3 * float(p.max())
    ok = U > floor
    q = np.where(ok, p / np.maximum(U, floor), 0.0).astype(np.float64)
    wt = np.where(ok, np.sqrt(npx * U / (U + 0.1 * float(U.max()))), 0.0).astype(np.float64)
    got_q, got_wt = profile_kernels.normalised_profile(p, U, npx, floor)
    assert np.array_equal(got_q, q) and np.array_equal(got_wt, wt / wt.max())


def test_axis_gradients_kernel_is_cv2_norm():
    rng = np.random.default_rng(4)
    for shape in [(2, 2), (3, 50), (50, 3), (100, 120)]:
        full = rng.integers(0, 256, (shape[0] + 5, shape[1] + 7), dtype=np.uint8)
        for g in (full[:shape[0], :shape[1]].copy(), full[2:2 + shape[0], 3:3 + shape[1]]):
            assert frame_kernels.axis_gradients(g) == (float(cv2.norm(g[1:], g[:-1], cv2.NORM_L1)),
                                                       float(cv2.norm(g[:, 1:], g[:, :-1], cv2.NORM_L1)))


def _blobs_reference(R, thr):
    """Boxes and peaks of the external contours of R > thr, by OpenCV, in its order."""
    mask = (cv2.threshold(R, math.floor(thr), 255, cv2.THRESH_BINARY)[1] if R.dtype == np.uint8
            else cv2.compare(R, float(thr), cv2.CMP_GT))
    out = []
    for c in cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0]:
        x, y, w, h = cv2.boundingRect(c)
        out.append((x, y, w, h, float(cv2.minMaxLoc(R[y:y + h, x:x + w])[1])))
    return out


@pytest.mark.parametrize("seed", range(3))
def test_external_blobs_are_opencvs_external_contours(seed):
    # Random textures (8-bit and float), rings with blobs in their holes, and nested rings.
    rng = np.random.default_rng(seed)
    cases = []
    for trial in range(300):
        h, w = int(rng.integers(2, 60)), int(rng.integers(2, 60))
        R = cv2.blur(rng.random((h, w)).astype(np.float32), (int(rng.integers(1, 6)),) * 2)
        cases.append((R if trial % 3 == 0 else (R * 255).astype(np.uint8), None))
    for trial in range(100):
        m = np.zeros((80, 80), np.uint8)
        for _ in range(int(rng.integers(1, 6))):
            cx, cy, r = int(rng.integers(0, 80)), int(rng.integers(0, 80)), int(rng.integers(3, 30))
            cv2.circle(m, (cx, cy), r, 200, int(rng.integers(1, 4)))
            cv2.circle(m, (cx, cy), int(rng.integers(0, max(r - 4, 1))), 150, -1)
        cases.append((m, 100.0))
    for R, thr in cases:
        thr = float(rng.uniform(R.min(), R.max())) if thr is None else thr
        n, x, y, w, h, pk = frame_kernels.external_blobs(R, frame_kernels.native_threshold(R, thr))
        assert list(zip(x.tolist(), y.tolist(), w.tolist(), h.tolist(), pk.tolist())) == _blobs_reference(R, thr)


def _greedy_union_reference(boxes, joins):
    """The Python loops the merging kernels replaced: pass by pass over the boxes sorted,
    each joined to the first merged box ``joins(b, m)`` accepts, until a pass joins none."""
    boxes = [list(b) for b in boxes]
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        out = []
        for b in sorted(boxes):
            for m in out:
                if joins(b, m):
                    m[0], m[1], m[2], m[3] = min(m[0], b[0]), max(m[1], b[1]), min(m[2], b[2]), max(m[3], b[3])
                    merged = True
                    break
            else:
                out.append(b)
        boxes = out
    return [tuple(b) for b in boxes]


def _merge_bands_reference(boxes, max_gap):
    """combine._merge_bands' rule."""
    def joins(b, m):
        band = b[1] - b[0] <= max_gap and m[1] - m[0] <= max_gap
        return (min(b[3], m[3]) - max(b[2], m[2]) >= 0.5 * min(b[3] - b[2], m[3] - m[2])
                and max(b[0] - m[1], m[0] - b[1]) <= (max_gap if band else 8))
    return _greedy_union_reference(boxes, joins)


def _merge_boxes_reference(boxes, max_gap):
    """disc.merge_boxes' rule."""
    return _greedy_union_reference(
        boxes, lambda b, m: b[2] < m[3] and m[2] < b[3] and max(b[0] - m[1], m[0] - b[1]) <= max_gap)


def test_box_merging_kernels_are_the_python_loops():
    rng = np.random.default_rng(5)
    for trial in range(3000):
        n, sc = int(rng.integers(0, 49)), int(rng.choice([20, 100, 400, 2000]))
        r0, c0 = rng.integers(0, sc, n), rng.integers(0, sc, n)
        boxes = [(int(a), int(a + rng.integers(1, sc // 4 + 2)), int(c), int(c + rng.integers(1, sc // 4 + 2)))
                 for a, c in zip(r0, c0)]
        gap = int(rng.choice([0, 8, 50, 200]))
        arr = np.array(boxes, np.int64).reshape(-1, 4)
        assert [tuple(b) for b in frame_kernels.merge_bands(arr, gap).tolist()] == _merge_bands_reference(boxes, gap)
        assert [tuple(b) for b in frame_kernels.merge_boxes(arr, gap).tolist()] == _merge_boxes_reference(boxes, gap)


def _search_frames():
    """8-bit grey frames for the search kernel: sizes reduced by 1, 2, 4 and 8, stripes
    either way, noise clipped at black, texture past the blob cap, many boxes, a large
    lit region, nothing at all."""
    rng = np.random.default_rng(7)
    out = {}

    def discs(h, w, spec, noise=3.0, bg=12.0, columns=False):
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        img = np.full((h, w), bg, np.float32)
        for cx, cy, r, period, level in spec:
            lines = xx if columns else yy
            on = ((lines // (period / 2)) % 2) == 0
            img += level * (((xx - cx) ** 2 + (yy - cy) ** 2 < r * r) & on)
        img += rng.normal(0.0, noise, img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)

    out["rig-size rows"] = discs(1536, 2048, [(850, 700, 28, 25, 200), (1200, 420, 25, 17, 180)])
    out["rig-size columns"] = discs(1536, 2048, [(850, 700, 28, 25, 200), (1200, 420, 25, 17, 120)], columns=True)
    out["s4 two near"] = discs(768, 1024, [(500, 300, 30, 12, 200), (500, 380, 30, 12, 90)])
    out["s2"] = discs(600, 800, [(300, 300, 40, 9, 220)], noise=8.0)
    out["s1"] = discs(240, 320, [(90, 120, 40, 12, 200), (230, 110, 30, 8, 150)])
    dark = rng.normal(0.0, 6.0, (768, 1024))
    dark[300:360, 400:460] += 150.0 * ((np.arange(300, 360) // 5) % 2 == 0)[:, None]
    out["clipped noise"] = np.clip(np.round(dark), 0, 255).astype(np.uint8)
    out["texture"] = (rng.random((768, 1024)) < 0.02).astype(np.uint8) * 200
    dots = np.zeros((768, 1024), np.uint8)
    for k in range(70):   # more boxes than the greedy merge takes, each one blob
        y, x = 40 + 90 * (k // 10), 40 + 95 * (k % 10)
        dots[y:y + 30, x:x + 30] = 100 + k
    out["many boxes"] = dots
    lit = np.full((1536, 2048), 10, np.uint8)
    lit[100:1400, 200:1800] = 90
    lit[600:660, 900:960] = 230
    out["large lit region"] = lit
    dots = np.zeros((768, 1024), np.uint8)
    for k in range(40):   # boxes the greedy merge joins, some pairs along the lines
        y, x = 40 + 170 * (k // 8) + 40 * (k % 2), 40 + 120 * (k % 8)
        dots[y:y + 24, x:x + 24] = 60 + 4 * k
    out["40 dots"] = dots
    # A dim lamp under strong noise: the vote falls back on line and column sums.
    out["dim noisy"] = discs(768, 1024, [(500, 380, 60, 14, 45)], noise=14.0, bg=30.0)
    out["black"] = np.zeros((768, 1024), np.uint8)
    out["flat"] = np.full((512, 512), 77, np.uint8)
    return out


@pytest.mark.parametrize("name", list(_search_frames()))
def test_search_kernel_is_the_python_search(name):
    from vlp_sim.vlp import detection
    img = _search_frames()[name]
    seen = set()
    for axis in ("auto", "rows", "columns"):
        for d_min in (10.0, 24.0):
            frame = Frame(img)
            got = detection._search(frame, axis, d_min, 200, None)
            ref = detection._search(frame, axis, d_min, 200, None, compiled=False)
            assert got == ref, (name, axis, d_min)
            assert all(isinstance(v, float) for v in got[:4])
            seen.add(got[5] > 0)
    if name not in ("black", "flat", "texture"):
        assert True in seen, f"{name}: the search found nothing, so the frame tests nothing"


def _surely_blanked(shape, circle):
    """The pixels rest_bound counts as blanked by ``circle`` (x, y, r in 1/16 px), NumPy."""
    cx, cy, r16 = circle
    rr = (r16 * 4096 + 32768) >> 16
    step = 90.0 if rr < 3 else (30.0 if rr < 10 else (18.0 if rr < 15 else 5.0))
    ri = r16 / 16.0 * math.cos(math.pi * step / 360.0) - 2.0
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    return ((xx - cx / 16.0) ** 2 + (yy - cy / 16.0) ** 2 <= ri * ri) if ri > 0 else np.zeros(shape, bool)


@pytest.mark.parametrize("seed", range(4))
def test_rest_bound_is_a_bound_on_the_blanked_maximum(seed):
    # cv2.circle (shift 4) blanks every pixel the bound leaves out, on circles of 0.3 to
    # 400 px, inside the window, cut by its border and outside it; the bound is never
    # below cv2.minMaxLoc over what is left (uint8 and float32 windows, 1-4 circles).
    rng = np.random.default_rng(seed)
    for trial in range(300):
        h, w = int(rng.integers(3, 160)), int(rng.integers(3, 160))
        circles = []
        for _ in range(int(rng.integers(1, 5))):
            r = float(np.exp(rng.uniform(math.log(0.3), math.log(400))))
            cx, cy = rng.uniform(-r, w + r), rng.uniform(-r, h + r)
            circles.append((int(round(cx * 16)), int(round(cy * 16)), int(round(r * 16))))
        free = (rng.random((h, w)) > 0.1).astype(np.uint8)
        blanked = free.copy()
        for cx, cy, r16 in circles:
            cv2.circle(blanked, (cx, cy), r16, 0, thickness=-1, shift=4)
            one = np.ones((h, w), np.uint8)
            cv2.circle(one, (cx, cy), r16, 0, thickness=-1, shift=4)
            assert not (_surely_blanked((h, w), (cx, cy, r16)) & (one == 1)).any(), (h, w, cx, cy, r16)
        for roi in (rng.integers(0, 256, (h, w), dtype=np.uint8), rng.random((h, w)).astype(np.float32)):
            exact = float(cv2.minMaxLoc(roi, blanked)[1])
            bound = grey_window_kernels.rest_bound(roi, free, np.array(circles, np.int64))
            assert bound >= exact
    # Nothing near the discs brighter than elsewhere: the bound is the maximum itself.
    roi = np.full((60, 80), 7, np.uint8)
    roi[24:37, 34:47] = 250
    roi[5, 70] = 30
    free = np.ones(roi.shape, np.uint8)
    circle = (40 * 16, 30 * 16, 16 * 16)
    assert grey_window_kernels.rest_bound(roi, free, np.array([circle], np.int64)) == 30.0
    cv2.circle(free, circle[:2], circle[2], 0, thickness=-1, shift=4)
    assert float(cv2.minMaxLoc(roi, free)[1]) == 30.0


@pytest.mark.parametrize("roll_rows", [True, False])
def test_grey_window_is_the_python_window_start(roll_rows):
    # grey_window's copy, levels, noise floor and first peel against the steps it
    # replaced: the crop (transposed with cv2 for column readout), window_levels and
    # peel_fit at half the peak above the background.
    from vlp_sim.vlp import disc
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:300, 0:400].astype(np.float64)
    cover = sum((((xx + dx - 180.3) ** 2 + (yy + dy - 140.6) ** 2) < 50 ** 2) for dx in (-0.375, -0.125, 0.125, 0.375)
                for dy in (-0.375, -0.125, 0.125, 0.375)) / 16.0   # an antialiased disc: circles fit it closely
    img = 8 + 200 * cover * ((((yy if roll_rows else xx) + 0.5) // 6) % 2 == 0)   # stripes across the readout lines
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    shape_rf = img.shape if roll_rows else img.shape[::-1]
    boxes = [(60, 230, 100, 260), (0, 120, 0, 90), (100, shape_rf[0], 150, shape_rf[1]), (10, 14, 10, 30)]
    n_bound = [0]
    for box in boxes:
        for thr, floor in ((20.0, 10.2), (20.0, 400.0), (300.0, 10.2)):
            r0, r1, c0, c1 = box
            native = img[r0:r1, c0:c1] if roll_rows else cv2.transpose(np.ascontiguousarray(img[c0:c1, r0:r1]))
            inside = (r0 > 0, r1 < shape_rf[0], c0 > 0, c1 < shape_rf[1])
            peak, bg, p50, p75 = window_kernels.window_levels(native, thr, *inside)
            code, roi, free, g_peak, g_bg, g_nf, res, recs, bound = disc.grey_window(
                img, roll_rows, box, shape_rf, thr, floor, 10.0, 2500.0, None)
            assert np.array_equal(roi, native)
            assert g_peak == peak
            if not peak > thr:
                assert code == 0
                continue
            nf = 5.0 * (p75 - p50) / 0.674
            assert (g_bg, g_nf) == (bg, nf)
            if peak - bg <= max(floor, nf):
                assert code == 1
                continue
            assert code == 2
            ref_free = np.empty(roi.shape, np.uint8)
            ref = disc._peel(np.ascontiguousarray(native), np.ascontiguousarray(native), bg, bg + 0.5 * (peak - bg),
                             ref_free, False, (c0 > 0, c1 < shape_rf[1]), (0.5 * roi.shape[1], 0.5 * roi.shape[0]),
                             10.0, 2500.0, None, 6)
            assert np.array_equal(free, ref_free)
            for g, r in zip(res, ref):
                assert np.array_equal(np.asarray(g), np.asarray(r), equal_nan=True)
            gstat, gsc, goff, poff = ref[9], ref[10], ref[11], ref[14]
            want = grey_window_kernels.disc_records(gstat, gsc, goff, poff, r0, c0, *roi.shape, *shape_rf, disc._BLURRED)
            assert np.array_equal(recs, want, equal_nan=True)
            # The bound of the light left once the measured discs are blanked, as
            # analyse_window blanks them (when they are all the peel's discs).
            circles = [(int(round((v[0] - c0) * 16)), int(round((v[1] - r0) * 16)), int(round((max(v[3], v[2]) + 3) * 16)))
                       for v, st in zip(want.tolist(), gstat.tolist()) if st == 2]
            if circles and 3 not in gstat.tolist() and not ref[8]:
                assert bound == grey_window_kernels.rest_bound(roi, ref_free, np.array(circles, np.int64))
                n_bound[0] += 1
            else:
                assert math.isnan(bound)
    assert n_bound[0] >= 1


def _streak_test_reference(img, roll_rows, m):
    """The first test of combine._continued, as written there."""
    P = m["period"]
    if not (m["beacon"] and P > 0 and math.isfinite(m.get("phase_line", math.nan))):
        return False
    Hr, Wr = img.shape if roll_rows else img.shape[::-1]
    c, r, ec, er = m["c"], m["r_"], m["ext_c"], m["ext_r"]
    ca, cb = max(int(math.ceil(c - ec)), 0), min(int(math.floor(c + ec)) + 1, Wr)
    if cb - ca < 2:
        return False
    L = int(math.ceil(1.25 * P)) + 2
    level = max(m["level"], 1e-12)
    for side in (-1, 1):
        edge = r + side * (er + 1.0)
        lo, hi = (math.floor(edge) - L, math.floor(edge)) if side < 0 else (math.ceil(edge), math.ceil(edge) + L)
        lo, hi = max(lo, 0), min(hi, Hr)
        if hi - lo < 2:
            continue
        raw = img[lo:hi, ca:cb] if roll_rows else img[ca:cb, lo:hi]
        if not float(cv2.minMaxLoc(raw)[1]) - m["bg"] < 0.5 * level:
            return True
    return False


def test_streak_sides_is_the_first_test_of_continued():
    rng = np.random.default_rng(5)
    img = rng.integers(0, 40, (200, 300), dtype=np.uint8)
    img[:, 140:160] = 200   # a streak along the columns
    for dtype in (np.uint8, np.uint16, np.float32):
        frame = img.astype(dtype)
        for roll_rows in (True, False):
            dets = []
            for _ in range(200):
                dets.append({"c": rng.uniform(-10, 310), "r_": rng.uniform(-10, 310), "ext_c": rng.uniform(0, 40),
                             "ext_r": rng.uniform(0, 40), "period": float(rng.choice([0.0, rng.uniform(2, 60)])),
                             "phase_line": float(rng.choice([math.nan, rng.uniform(0, 50)])),
                             "beacon": bool(rng.random() < 0.8), "level": rng.uniform(0, 400), "bg": rng.uniform(0, 30)})
            det = np.array([[m["c"], m["r_"], m["ext_c"], m["ext_r"], m["period"], m["phase_line"],
                             1.0 if m["beacon"] else 0.0, m["level"], m["bg"]] for m in dets])
            got = frame_kernels.streak_sides(frame, roll_rows, det, 0.5)
            want = [_streak_test_reference(frame, roll_rows, m) for m in dets]
            assert got.tolist() == want
            assert 4 < sum(want) < 196   # both answers are tested


def test_disc_records_are_the_python_records():
    # disc_records (status 2: circles with their stripes measured) against disc._disc on
    # the groups of many windows: striped discs of many sizes, periods and duties, cut by
    # the window's and the image's borders, sharp and blurred, with noise.
    from vlp_sim.vlp import disc
    rng = np.random.default_rng(11)
    n_cmp = 0
    for trial in range(300):
        h, w = int(rng.integers(40, 200)), int(rng.integers(40, 200))
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        r = rng.uniform(4, 0.6 * min(h, w))
        cx, cy = rng.uniform(-0.3 * r, w + 0.3 * r), rng.uniform(-0.3 * r, h + 0.3 * r)
        period = rng.uniform(3, 60)
        on = ((yy + rng.uniform(0, period)) % period) < rng.uniform(0.2, 0.8) * period
        img = 10.0 + 180.0 * (((xx - cx) ** 2 + (yy - cy) ** 2 < r * r) & on)
        if trial % 3 == 0:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 2.0))
        img = np.clip(img + rng.normal(0, rng.uniform(0, 4), img.shape), 0, 255).astype(np.uint8)
        r0, c0 = int(rng.integers(0, 3)) * int(rng.integers(0, 50)), int(rng.integers(0, 3)) * int(rng.integers(0, 50))
        img_shape = (r0 + h + int(rng.integers(0, 2)) * 30, c0 + w + int(rng.integers(0, 2)) * 30)
        bg = float(np.median(img))
        peak = float(img.max())
        if peak - bg < 20:
            continue
        free = np.empty((h, w), np.uint8)
        res = disc._peel(img, img, bg, bg + 0.5 * (peak - bg), free, False, (c0 > 0, c0 + w < img_shape[1]),
                         (0.5 * w, 0.5 * h), 10.0, 2500.0, None, 6)
        gstat, gsc, goff, xs, ys, poff, vr, nv, lev = res[9:]
        recs = grey_window_kernels.disc_records(gstat, gsc, goff, poff, r0, c0, h, w, img_shape[0],
                                           img_shape[1], disc._BLURRED).tolist()
        for g in range(gstat.size):
            if gstat[g] != 2:
                continue
            q0, q1, p0, p1 = goff[g], goff[g + 1], poff[g], poff[g + 1]
            sc = gsc[g].tolist()
            want = disc._disc(2, xs[q0:q1], ys[q0:q1], sc[:14], [vr[p0:p1], nv[p0:p1], lev[p0:p1]] + sc[14:],
                              (h, w), img, bg, (r0, c0), img_shape, 10.0, 2500.0)
            got = disc._record(recs[g], bg, (lev[p0:p1], nv[p0:p1], vr[p0:p1] + r0))
            if want is None:
                assert math.isnan(recs[g][0])
                continue
            assert list(got) == list(want)
            for k in want:
                if k == "profile":
                    assert all(np.array_equal(a, b) for a, b in zip(got[k], want[k]))
                else:
                    assert type(got[k]) is type(want[k]) and (got[k] == want[k] or (got[k] != got[k] and want[k] != want[k])), k
            n_cmp += 1
    assert n_cmp > 60
