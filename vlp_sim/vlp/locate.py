"""End to end: image in, camera pose out (detect -> identify -> solve).

:func:`locate` (and :func:`locate_detailed`, which also returns the detections,
IDs and stage timings) is what ``vlp-sim locate IMAGE --scene SCENE`` runs, on a
rendered frame or a real photo alike (docs/design.md section 14):

1. the image must be the scene camera's stored image: its size is checked
   first (a rotated or resized photo would be solved with wrong intrinsics);
2. a blown-out image (most pixels saturated) fails with that reason;
3. LEDs are detected along the camera's rolling axis;
4. they are identified by the physics-based frequency decoder
   (:mod:`vlp_sim.vlp.decoder`) when the scene's codebook is frequency-only or
   ``model="frequency"``, else by the trained LED-ID classifier;
5. the pose is solved inside the scene's room (:func:`room_bounds`).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import VlpSimError
from ..resources import data_dir
from ..sim.scene import Scene
from .decoder import DEFAULT_TOLERANCE, FrequencyDecoder, is_frequency_only, measured_frequency
from .consensus import consensus_fix
from .detection import DetectionCapWarning, LedObservation, detect_leds
from .gates import centre_sigma_px, drive_candidates
from .solver import Fix

#: ``model`` value that selects the frequency decoder instead of a trained classifier.
FREQUENCY = "frequency"

#: An image with more than this fraction of its pixels within 2 % of full scale is
#: blown out: LED stripes cannot be told from saturated glare.
BLOWN_OUT_FRACTION = 0.4

#: The room box a fix must lie in is widened by this fraction of the room's
#: largest extent on every side (m/m): real centres are good to a few px, and a
#: camera on the floor then solves a few cm below it.
ROOM_MARGIN = 0.05


@dataclass(frozen=True)
class IdentifiedLed:
    """A detected LED with the ID the classifier or the decoder gave it."""

    led_id: int
    center_px: tuple
    observation: LedObservation


def default_model_path(scene: Scene) -> Path:
    """The model vlp_sim ships for the scene's codebook (``models/<codebook>.json``)."""
    name = scene.codebook.name if scene.codebook is not None else scene.name
    return data_dir("models") / f"{name}.json"


_MODEL_CACHE: dict = {}


def load_model(model=None, scene: Scene | None = None):
    """A :class:`vlp_sim.vlp.classifier.LedIdClassifier` from a path, an instance, or the default."""
    from .classifier import LedIdClassifier

    if model is not None and not isinstance(model, (str, Path)):
        return model
    path = Path(model) if model is not None else default_model_path(scene)
    if not path.exists():
        hint = "" if model is not None else " (regenerate it with `bash scripts/run_led_id.sh`)"
        raise VlpSimError(f"model file not found: {path}{hint}")
    key = (str(path.resolve()), path.stat().st_mtime_ns)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = LedIdClassifier.load(path)
    return _MODEL_CACHE[key]


def id_method(scene: Scene, model=None) -> str:
    """``"frequency"`` or ``"classifier"``: how :func:`locate` identifies LEDs.

    The decoder when ``model == "frequency"``, or when no model is given and the
    scene's codebook is frequency-only (each frequency once); the classifier
    otherwise (a given model, or a codebook that needs duty or codewords).
    """
    if isinstance(model, str) and model == FREQUENCY:
        return FREQUENCY
    if model is None and scene.codebook is not None and is_frequency_only(scene.codebook):
        return FREQUENCY
    return "classifier"


def identify(observations: list, model, led_map: dict) -> tuple:
    """Classify detections; keep one per ID (the most confident) and IDs in the map.

    Returns
    -------
    (list of IdentifiedLed, list of str)
        The identified LEDs and notes on what was dropped.
    """
    ident, notes, _ = _classify(observations, model, led_map)
    return ident, notes


def _classify(observations, model, led_map):
    notes = []
    if not observations:
        return [], notes, []
    ids = [int(i) for i in model.predict_observations(observations)]
    best: dict = {}
    for obs, led_id in zip(observations, ids):
        if led_id not in led_map:
            notes.append(f"LED classified as ID {led_id}, which the map lacks")
            continue
        if led_id in best:
            notes.append(f"two LEDs classified as ID {led_id}; kept the more confident")
            if obs.confidence <= best[led_id].observation.confidence:
                continue
        best[led_id] = IdentifiedLed(led_id, obs.center_px, obs)
    return [best[k] for k in sorted(best)], notes, ids


def identify_by_frequency(observations: list, decoded: list, led_map: dict) -> tuple:
    """The identified LEDs of decoded detections: one per ID, IDs in the map.

    Of two detections decoded as one ID, the one with the more certain match
    (larger confidence, then smaller frequency error) is kept.

    Returns
    -------
    (list of IdentifiedLed, list of str)
    """
    notes = []
    best: dict = {}
    for obs, dec in zip(observations, decoded):
        if not dec.identified:
            continue
        if dec.led_id not in led_map:
            notes.append(f"LED decoded as ID {dec.led_id}, which the map lacks")
            continue
        key = (dec.confidence, -abs(dec.error_rel))
        if dec.led_id in best:
            notes.append(f"two LEDs decoded as ID {dec.led_id} ({dec.nominal_hz:g} Hz); kept the closer match")
            if key <= best[dec.led_id][0]:
                continue
        best[dec.led_id] = (key, IdentifiedLed(dec.led_id, obs.center_px, obs))
    return [best[k][1] for k in sorted(best)], notes


def check_image_size(image: np.ndarray, camera, where: str = "image") -> None:
    """Raise unless ``image`` is the camera's stored image size.

    Raises
    ------
    VlpSimError
        Naming both sizes (width x height, px); a transposed size gets a hint on
        the storage rotation.
    """
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3):
        return  # the detector reports malformed arrays itself
    H, W = image.shape[:2]
    if (W, H) == (camera.width, camera.height):
        return
    msg = (f"{where} is {W} x {H} px but the camera is {camera.width} x {camera.height} px "
           "(width x height)")
    if (H, W) == (camera.width, camera.height):
        msg += (": the photo is turned a quarter turn from what the camera describes; set the scene's "
                "[camera] storage_rotation_deg (or the camera file's [storage] rotation_deg)")
    else:
        msg += ": locate needs the camera's full-size image (not resized or cropped)"
    raise VlpSimError(msg)


def exposure_problem(image: np.ndarray) -> str:
    """A one-line reason when the image is blown out, else ``""``.

    Counts, on a sparse sample, the pixels within 2 % of full scale (255 for
    8-bit; for 16-bit the smallest 2^b - 1 holding the maximum; 1.0 for float).
    """
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or image.size == 0:
        return ""
    # Sample before reducing the channels: a channel maximum over a whole 33.6 MP
    # photo costs 0.8 s, over the ~20000 sampled pixels nothing.
    step = max(1, int(math.sqrt(image.shape[0] * image.shape[1] / 20000.0)))
    g = image[::step, ::step]
    g = g if g.ndim == 2 else g.max(axis=2) if g.shape[2] <= 4 else g[..., 0]
    s = np.asarray(g, dtype=np.float64)
    if image.dtype == np.uint8:
        full = 255.0
    elif image.dtype == np.uint16:
        m = float(s.max())
        full = next(float(2 ** b - 1) for b in (8, 10, 12, 14, 16) if m <= 2 ** b - 1)
    else:
        full = 1.0
    frac = float(np.count_nonzero(s >= 0.98 * full)) / s.size
    if frac > BLOWN_OUT_FRACTION:
        return (f"image is blown out: {100 * frac:.0f} % of its pixels are saturated (more than "
                f"{100 * BLOWN_OUT_FRACTION:g} %); shorten the exposure")
    return ""


def room_bounds(scene: Scene) -> tuple:
    """((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) (m): where a fix may put the camera.

    The room, widened by :data:`ROOM_MARGIN` of its largest extent.
    """
    r = scene.room
    m = ROOM_MARGIN * max(r.size_m)
    return ((-r.half_x - m, r.half_x + m), (-r.half_y - m, r.half_y + m), (-m, r.height + m))


@dataclass(frozen=True)
class LocateResult:
    """A fix with what led to it and how long each stage took (s).

    ``decoded`` holds one :class:`~vlp_sim.vlp.decoder.Decoded` per detection
    (frequency method) and ``predicted`` one classifier ID per detection
    (classifier method), both aligned with ``detections``.
    """

    fix: Fix
    identified: tuple
    detections: tuple
    t_detect_s: float
    t_classify_s: float
    t_solve_s: float
    notes: tuple = ()
    id_method: str = "classifier"
    decoded: tuple = ()
    predicted: tuple = ()
    row_time_s: float | None = None

    @property
    def t_total_s(self) -> float:
        return self.t_detect_s + self.t_classify_s + self.t_solve_s

    def leds(self) -> list:
        """One JSON-safe dictionary per detection (px, lines, Hz), for reports and the CLI.

        Keys: ``center_px``, ``radius_px``, ``bbox``, ``detection_confidence``,
        ``stripe_period_rows``, ``frequency_hz`` (measured, from the camera's
        row time; None without a period), ``led_id`` (None when not
        identified), ``used`` (whether the fix used this detection), and with
        the frequency method the decoder's ``id_status``, ``nominal_hz``,
        ``frequency_error_rel``, ``id_confidence``, ``id_margin_sigma``,
        ``id_reason``.
        """
        kept = {id(i.observation) for i in self.identified}
        # A suspect fix is a pose too (with its doubt): its LEDs were used.
        used_ids = set(self.fix.leds_used) if self.fix.status in ("ok", "suspect") else set()
        out = []
        for k, obs in enumerate(self.detections):
            P = float(obs.stripe_period_rows)
            d = {"center_px": [float(obs.center_px[0]), float(obs.center_px[1])],
                 "radius_px": float(obs.radius_px), "bbox": [int(b) for b in obs.bbox],
                 "detection_confidence": float(obs.confidence),
                 "stripe_period_rows": P if P > 0 else None, "frequency_hz": None, "led_id": None}
            if self.row_time_s:
                f, _ = measured_frequency(obs, self.row_time_s)
                d["frequency_hz"] = f
            if self.decoded:
                d.update({k2: v for k2, v in self.decoded[k].to_dict().items() if k2 != "led_id"})
                d["led_id"] = self.decoded[k].led_id if self.decoded[k].identified else None
            elif self.predicted:
                d["led_id"] = int(self.predicted[k])
            ident = next((i for i in self.identified if i.observation is obs), None)
            d["used"] = bool(ident is not None and id(obs) in kept and ident.led_id in used_ids)
            out.append(d)
        return out

    def to_dict(self) -> dict:
        """The JSON ``vlp-sim locate`` prints: the fix's fields plus detections, IDs and timings."""
        out = self.fix.to_dict()
        out.update({"leds_detected": len(self.detections), "leds_identified": len(self.identified),
                    "id_method": self.id_method, "leds": self.leds(),
                    "time_s": round(self.t_total_s, 6),
                    "time_stages_s": {"detect": round(self.t_detect_s, 6), "identify": round(self.t_classify_s, 6),
                                      "solve": round(self.t_solve_s, 6)}})
        out["notes"] = list(self.notes)
        return out


def locate_detailed(image: np.ndarray, scene: Scene, model=None, method: str = "auto",
                    gravity: tuple | None = None, camera=None, min_confidence: float = 0.3,
                    tolerance: float = DEFAULT_TOLERANCE, row_time_se_s: float = 0.0,
                    near_xy: tuple | None = None) -> LocateResult:
    """:func:`locate` with the detections, IDs and stage timings.

    Parameters
    ----------
    image : ndarray
        Grey or BGR, uint8 or uint16: the camera's stored image, full size.
    scene : Scene
        Gives the LED map, the codebook, the room, the camera intrinsics and
        the rolling axis.
    model : path, LedIdClassifier or "frequency", optional
        LED-ID classifier, or ``"frequency"`` for the decoder. Default: the
        decoder when the scene's codebook is frequency-only, else the project's
        model for the codebook (:func:`id_method`).
    method : str
        Solver method (see :func:`vlp_sim.solve_pose`).
    gravity : (roll_deg, pitch_deg), optional
        Camera tilt from an IMU (deg).
    camera : Camera, optional
        Intrinsics to solve with (default the scene's).
    min_confidence : float
        Detections below this confidence (e.g. stripeless reflections) are ignored.
    tolerance : float
        The decoder's frequency tolerance (relative; :class:`~vlp_sim.vlp.decoder.FrequencyDecoder`),
        also the drive acceptance region of the classifier's IDs (:func:`~vlp_sim.vlp.gates.drive_candidates`).
    row_time_se_s : float
        Standard error of the camera's row time (s), for the decoder.
    near_xy : (x, y), optional
        Prior camera position (m), known to within half the ID reuse distance:
        chooses between the placements of a building whose IDs repeat
        (:mod:`vlp_sim.vlp.consensus`).

    Returns
    -------
    LocateResult
        Its ``fix`` is gated (:mod:`vlp_sim.vlp.gates`): "ok", "suspect" or
        "failed" with the reason.

    Raises
    ------
    VlpSimError
        An image whose size is not the camera's (both sizes named), a missing
        model file, bad decoder parameters.
    """
    cam = camera or scene.camera
    check_image_size(image, cam)
    t0 = time.perf_counter()
    problem = exposure_problem(image)
    if problem:
        return LocateResult(Fix.failed(problem), (), (), time.perf_counter() - t0, 0.0, 0.0, (),
                            id_method(scene, model), row_time_s=cam.row_time_s)
    t_check = time.perf_counter() - t0
    stage = identify_stage(image, scene, model, cam, min_confidence, tolerance, row_time_se_s)
    t1 = time.perf_counter()
    fix, used = solve_stage(stage, scene, cam, method, gravity, near_xy)
    t2 = time.perf_counter()
    # The exposure check is part of looking at the image: counted with detection.
    return stage.result(fix, used, t_check + stage.t_detect_s, stage.t_identify_s, t2 - t1)


@dataclass
class IdentifyStage:
    """Detections with their candidate IDs: what :func:`solve_stage` needs (internal to locate and experiments)."""

    how: str
    found: int
    dets: list
    hyps: list
    decoded: tuple
    predicted: tuple
    notes: list
    row_time_s: float
    min_confidence: float
    t_detect_s: float = 0.0
    t_identify_s: float = 0.0
    capped: bool = False

    def result(self, fix, used, t_detect, t_identify, t_solve) -> LocateResult:
        ident = tuple(IdentifiedLed(int(lid), self.dets[k].center_px, self.dets[k]) for k, lid, _ in
                      sorted(used, key=lambda a: a[1]))
        fix = self.explain(fix)
        notes = list(self.notes) + [f"dropped LED at ({d['center_px'][0]:.0f}, {d['center_px'][1]:.0f}) px "
                                    f"(ID {d['led_id']}): {d['reason']}" for d in fix.dropped]
        return LocateResult(fix, ident, tuple(self.dets), t_detect, t_identify, t_solve, tuple(notes), self.how,
                            self.decoded, self.predicted, self.row_time_s)

    def explain(self, fix):
        """The fix with a failure reason that says what the detection and identification found."""
        if fix.status != "failed":
            return fix
        if not self.dets:
            weak = self.found - len(self.dets)
            return replace(fix, reason="no LED detected in the image" + (
                f" ({weak} candidate{'s' if weak > 1 else ''} below detection confidence {self.min_confidence:g})"
                if weak else ""))
        n_id = sum(1 for h in self.hyps if h)
        if not n_id and self.how == FREQUENCY:
            return replace(fix, reason="no LED identified: " + _why_none(self.decoded))
        if not n_id:
            return replace(fix, reason=f"no LED identified: {len(self.dets)} detected, none with a drive inside the "
                                       "codebook's acceptance region for the ID the classifier gave")
        if self.how == FREQUENCY:
            left = [d for d in self.decoded if d.status in ("refused", "ambiguous")]
            if left:
                what = ", ".join(f"{d.frequency_hz:.0f} Hz ({100 * d.error_rel:+.1f} % from {d.nominal_hz:g})"
                                 for d in left)
                return replace(fix, reason=f"{n_id} LED(s) identified, not identified: {what}; {fix.reason}")
        return fix


def identify_stage(image, scene: Scene, model, cam, min_confidence: float = 0.3,
                   tolerance: float = DEFAULT_TOLERANCE, row_time_se_s: float = 0.0) -> IdentifyStage:
    """Detect the LEDs and give each its candidate IDs (the drive gate of :mod:`vlp_sim.vlp.gates`).

    A detection's candidates are the decoder's or classifier's ID, when its
    measured drive lies inside that ID's acceptance region, then the other IDs
    whose regions hold it (at most :data:`MAX_HYPOTHESES`); an LED whose drive
    lies in no region gets none and is not used.
    """
    how = id_method(scene, model)
    if how == FREQUENCY:
        if scene.codebook is None:
            raise VlpSimError(f"scene {scene.name} has no codebook: the frequency decoder needs one")
        decoder = FrequencyDecoder(scene.codebook, cam.row_time_s, row_time_se_s=row_time_se_s,
                                   tolerance=tolerance)
    else:
        clf = load_model(model, scene)
    known = {led.id for led in scene.leds}
    t0 = time.perf_counter()
    stats: dict = {}
    with warnings.catch_warnings():
        # Surfaced as a note of the fix instead (below).
        warnings.simplefilter("ignore", DetectionCapWarning)
        found = detect_leds(image, rolling_axis=cam.rolling_axis, stats=stats)
    dets = [d for d in found if d.confidence >= min_confidence]
    t1 = time.perf_counter()
    notes = []
    if stats.get("capped"):
        notes.append(f"detection work cap reached: {stats.get('windows_skipped', 0)} window(s), "
                     f"{stats.get('blobs', 0) - stats.get('blobs_kept', 0)} candidate region(s) and "
                     f"{stats.get('steps_refused', 0)} step(s) skipped; LEDs may be missing from the fix")
    decoded, predicted = (), ()
    if how == FREQUENCY:
        decoded = tuple(decoder.decode_all(dets))
        tops = [d.led_id if d.status in ("identified", "ambiguous") else None for d in decoded]
    else:
        predicted = tuple(int(i) for i in clf.predict_observations(dets)) if dets else ()
        tops = list(predicted)
    hyps = []
    cb = scene.codebook
    for k, (obs, top) in enumerate(zip(dets, tops)):
        acc = drive_candidates(obs, cb, cam.row_time_s, tolerance, row_time_se_s) if cb is not None else None
        if acc is None:  # codewords: the drive is not read from the stripes; trust the ID
            h = [top] if top is not None else []
        else:
            inside = [i for i, _ in acc]
            h = ([top] if top in inside else []) + [i for i in inside if i != top]
            if how != FREQUENCY and top is not None and top not in inside:
                f, _ = measured_frequency(obs, cam.row_time_s)
                where = f"{f:.0f} Hz, duty {obs.duty_ratio:.2f}" if f else "no stripe period"
                notes.append(f"LED at ({obs.center_px[0]:.0f}, {obs.center_px[1]:.0f}) px classified as ID {top}, "
                             f"but its drive ({where}) lies outside that ID's acceptance region"
                             + (f"; candidates {inside}" if inside else "; not used"))
            if how == FREQUENCY and decoded[k].status != "identified":
                h = [i for i in h if decoded[k].status == "ambiguous"]
        unknown = [i for i in h if i not in known]
        if unknown:
            notes.append(f"LED identified as ID {unknown[0]}, which the map lacks")
        hyps.append([i for i in h if i in known][:MAX_HYPOTHESES])
    t2 = time.perf_counter()
    return IdentifyStage(how, len(found), dets, hyps, decoded, predicted, notes, cam.row_time_s, min_confidence,
                         t1 - t0, t2 - t1, bool(stats.get("capped")))


#: Candidate IDs kept per detection.
MAX_HYPOTHESES = 3


def scene_geometry(scene: Scene, cam) -> dict:
    """What consensus needs of a scene, computed once: ID -> positions (m), reuse and view distances (m)."""
    key = (id(scene), id(cam))
    if _GEOM_CACHE.get("key") != key:
        pos: dict = {}
        for led in scene.leds:
            pos.setdefault(led.id, []).append(led.position_m)
        pos = {k: np.asarray(v, float).reshape(-1, 3) for k, v in pos.items()}
        reuse = scene.id_reuse_distance_m() if scene.ids_repeat else math.inf
        view = math.inf
        if scene.ids_repeat:
            # Widest ceiling patch in view: the image diagonal from the floor, plus a luminaire's size.
            zmax = max(p[2] for v in pos.values() for p in v) + ROOM_MARGIN * max(scene.room.size_m)
            half = math.hypot(cam.width, cam.height) / 2.0 / min(cam.fx, cam.fy)
            view = 2.0 * zmax * half + 1.0
        _GEOM_CACHE.clear()
        _GEOM_CACHE.update(key=key, positions=pos, reuse=reuse, view=view, bounds=room_bounds(scene))
    return _GEOM_CACHE


_GEOM_CACHE: dict = {}


def solve_stage(stage: IdentifyStage, scene: Scene, cam, method="auto", gravity=None, near_xy=None) -> tuple:
    """The gated consensus fix of an :class:`IdentifyStage` (:func:`~vlp_sim.vlp.consensus.consensus_fix`)."""
    g = scene_geometry(scene, cam)
    px = [d.center_px for d in stage.dets]
    sig = [centre_sigma_px(d) for d in stage.dets]
    return consensus_fix(px, sig, stage.hyps, g["positions"], cam, method, gravity, g["bounds"], near_xy,
                         g["reuse"], g["view"], [d.confidence for d in stage.dets], scene.camera_level)


def _why_none(decoded) -> str:
    """One line on why none of the decoded detections was identified."""
    freqs = [f"{d.frequency_hz:.0f} Hz" for d in decoded if d.frequency_hz is not None]
    n_flat = sum(1 for d in decoded if d.status == "unmodulated")
    parts = []
    if freqs:
        parts.append(f"measured {', '.join(freqs)}, none matching the codebook")
    if n_flat:
        parts.append(f"{n_flat} without stripes")
    return "; ".join(parts) or "nothing decoded"


def locate(image: np.ndarray, scene: Scene, model=None, method: str = "auto", gravity: tuple | None = None,
           near_xy: tuple | None = None) -> Fix:
    """Camera pose from one image of the scene's LEDs.

    Detects the LEDs (:func:`vlp_sim.detect_leds`), identifies them (frequency
    decoder or LED-ID classifier, see :func:`locate_detailed`) and solves the
    pose (:func:`vlp_sim.solve_pose`) inside the scene's room.

    Parameters
    ----------
    image : ndarray
        Grey or BGR, uint8 or uint16, the size of the scene's camera.
    scene : Scene
        The rig: LED map (m), codebook, room, camera intrinsics (px).
    model : path, LedIdClassifier or "frequency", optional
        See :func:`locate_detailed`.
    method : str
        ``auto`` (PnP with 3+ LEDs, exact with 2), ``exact``, ``paper`` or ``pnp``.
    gravity : (roll_deg, pitch_deg), optional
        IMU tilt (deg).
    near_xy : (x, y), optional
        Prior position (m) where IDs repeat (see :func:`locate_detailed`).

    Returns
    -------
    Fix
        ``status`` "ok" with ``position_m`` (m), ``yaw_deg`` (and roll and pitch
        with PnP) when every plausibility gate passed (:mod:`vlp_sim.vlp.gates`);
        "suspect" (a pose, with the reason it is doubtful) or "failed" with a reason.
    """
    return locate_detailed(image, scene, model, method, gravity, near_xy=near_xy).fix
