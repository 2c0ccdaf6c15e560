"""Feature tables: the detector run over a generated dataset, each detection paired with its label.

:func:`extract_features` runs :func:`vlp_sim.vlp.detection.detect_leds` on every
frame of a dataset, pairs each detection with the labelled LED whose projected
centre is nearest (within the label's radius), and keeps the true LED-ID, the
pose index (for splits by pose), the camera height and the distance. The table
is cached next to the dataset, keyed by the SHA-256 of its card and of the
detector's source, so training and evaluation do not redo detection.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import VlpSimError
from ..io import MAX_IMAGE_BYTES, MAX_JSON_BYTES, atomic_write_bytes, parse_json, read_bytes_limited, read_image, sha256_file
from ..progress import Progress
from ..vlp.features import observation_features

__all__ = ["FeatureTable", "extract_features"]

_CACHE_NAME = "led_id_features.npz"
_CACHE_SCHEMA = 2
# Observation fields kept in the feature table, in LedObservation order; the
# feature vectors are rebuilt from them through LedObservation.features so that
# the detector stays the one place that defines a feature.
_OBS_FIELDS = ("u_px", "v_px", "area_px", "bright_stripes", "duty_ratio", "stripe_period_rows", "confidence",
               "touches_border", "radius_px")


@dataclass
class FeatureTable:
    """Detections paired with their labels: one row per labelled visible LED.

    Attributes
    ----------
    columns : dict of str -> ndarray
        Per-row arrays of equal length:

        - ``frame``, ``pose_index``, ``slot``, ``led_id`` (int): where the LED was and its true ID;
        - ``detected`` (bool): a detection was paired with the label;
        - ``fully_visible`` (bool): the label says the whole disc lies inside the frame;
        - ``z_m`` (m): camera height; ``distance_m`` (m): camera-to-LED distance; ``depth_m``
          (m): the LED's depth along the optical axis (the image radius is ``f D / (2 depth)``);
        - ``label_u_px``, ``label_v_px`` (px): projected centre from the labels;
        - ``match_px`` (px): distance between label and detection centres (nan if missed);
        - the detection's fields (nan where missed): ``u_px``, ``v_px`` (px), ``area_px``
          (px^2), ``bright_stripes`` (count), ``duty_ratio`` (1), ``stripe_period_rows``
          (lines, 0 when not measured), ``confidence`` (1), ``touches_border`` (0/1),
          ``radius_px`` (px).
    meta : dict
        ``dataset`` (name), ``card_sha256``, ``config_digest``, ``codebook`` (name and
        IDs), ``rolling_axis``, ``frames``, ``spurious`` (detections paired with no label)
        and ``spurious_per_frame`` statistics.
    """

    columns: dict
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.columns["led_id"]))

    @property
    def detected(self) -> np.ndarray:
        return self.columns["detected"].astype(bool)

    def observations(self, mask: np.ndarray | None = None) -> list:
        """The detections (``detected`` rows, optionally also ``mask``) as LedObservation."""
        from ..vlp.detection import LedObservation

        c = self.columns
        m = self.detected if mask is None else (self.detected & mask)
        out = []
        for i in np.nonzero(m)[0]:
            out.append(LedObservation(
                center_px=(float(c["u_px"][i]), float(c["v_px"][i])), bbox=(0, 0, 0, 0),
                area_px=float(c["area_px"][i]), bright_stripes=int(c["bright_stripes"][i]),
                duty_ratio=float(c["duty_ratio"][i]), stripe_period_rows=float(c["stripe_period_rows"][i]),
                confidence=float(c["confidence"][i]), touches_border=bool(c["touches_border"][i]),
                radius_px=float(c["radius_px"][i])))
        return out

    def features(self, kind: str, mask: np.ndarray | None = None) -> np.ndarray:
        """(n, F) feature matrix of the detected rows (and ``mask``), in row order."""
        return observation_features(self.observations(mask), kind)

    def select(self, mask: np.ndarray) -> "FeatureTable":
        """A table of the rows where ``mask`` is true (same meta)."""
        mask = np.asarray(mask, bool)
        return FeatureTable({k: v[mask] for k, v in self.columns.items()}, dict(self.meta))

    @staticmethod
    def concatenate(tables: list) -> "FeatureTable":
        """Rows of several tables; ``pose_index`` is offset so that poses of different datasets stay apart."""
        if len(tables) == 1:
            return tables[0]
        cols, off = {}, 0
        for t in tables:
            c = dict(t.columns)
            c["pose_index"] = c["pose_index"] + off
            off = int(c["pose_index"].max()) + 1 if len(t) else off
            for k, v in c.items():
                cols.setdefault(k, []).append(v)
        meta = {"dataset": "+".join(t.meta.get("dataset", "?") for t in tables),
                "card_sha256": hashlib.sha256("".join(t.meta.get("card_sha256", "") for t in tables)
                                              .encode()).hexdigest(),
                "parts": [t.meta for t in tables], "codebook": tables[0].meta.get("codebook"),
                "spurious": sum(t.meta.get("spurious", 0) for t in tables),
                "frames": sum(t.meta.get("frames", 0) for t in tables)}
        return FeatureTable({k: np.concatenate(v) for k, v in cols.items()}, meta)

    def save(self, path: str | Path) -> None:
        """Write the table as an NPZ that loads with ``allow_pickle=False``."""
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, _meta=np.array(json.dumps(self.meta, sort_keys=True)),
                            **{f"c_{k}": np.asarray(v) for k, v in self.columns.items()})
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> "FeatureTable":
        import io

        raw = read_bytes_limited(path, MAX_IMAGE_BYTES, "feature table")
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                meta = json.loads(str(z["_meta"]))
                cols = {k[2:]: z[k] for k in z.files if k.startswith("c_")}
        except (OSError, ValueError, KeyError) as exc:
            raise VlpSimError(f"{path}: not a vlp_sim feature table ({exc})") from None
        return cls(cols, meta)


def _file_sha(path: Path) -> str:
    return sha256_file(path, MAX_JSON_BYTES, "source file")[0]


#: The modules whose code decides a detection's features (vlp_sim.vlp.<name>).
_DETECTOR_MODULES = ("detection", "candidates", "disc", "combine", "envelope", "stripes", "features")


def _detector_digest() -> str:
    # A change to the detector changes the features: the cache must not outlive it.
    import hashlib
    import importlib

    h = hashlib.sha256()
    for name in _DETECTOR_MODULES:
        h.update(_file_sha(Path(importlib.import_module(f"vlp_sim.vlp.{name}").__file__)).encode())
    return h.hexdigest()


def _read_csv(path: Path) -> list[dict]:
    import io

    raw = read_bytes_limited(path, MAX_JSON_BYTES, "label table")
    try:
        return list(csv.DictReader(io.StringIO(raw.decode("utf-8"), newline="")))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise VlpSimError(f"{path}: damaged label table ({exc})") from None


def _load_card(ds: Path) -> tuple[dict, str]:
    if not ds.is_dir():
        raise VlpSimError(f"DATASET: {ds} is not a folder")
    p = ds / "card.json"
    if not p.exists():
        raise VlpSimError(f"{p}: missing (not a finished vlp_sim dataset; run `vlp-sim dataset` to resume)")
    try:
        raw = read_bytes_limited(p, MAX_JSON_BYTES, "dataset card")
        card = parse_json(raw, str(p))
    except VlpSimError as exc:
        raise VlpSimError(f"not a readable dataset card: {exc}") from None
    if not isinstance(card, dict) or card.get("kind") != "vlp_sim dataset":
        raise VlpSimError(f"{p}: not a vlp_sim dataset card")
    return card, hashlib.sha256(raw).hexdigest()


def _card_codebook(card: dict) -> dict:
    cfg = card.get("config", {})
    cb = cfg.get("codebook")
    if cb:
        return {"name": cb["name"], "ids": sorted(int(p["id"]) for p in cb["profiles"]),
                "profiles": sorted(cb["profiles"], key=lambda p: p["id"])}
    leds = cfg.get("scene", {}).get("leds", [])
    profiles = sorted(({"id": int(led["id"]), **{k: v for k, v in led["profile"].items() if k != "id"}}
                       for led in leds), key=lambda p: p["id"])
    name = cfg.get("scene", {}).get("name", "scene")
    return {"name": name, "ids": [p["id"] for p in profiles], "profiles": profiles}


def _detect_frame(task):
    """Worker: detections of one frame as plain tuples (picklable)."""
    from ..vlp.detection import detect_leds

    path, axis = task
    img = read_image(path)   # bounded read, pixel count checked before decoding
    return [(o.center_px[0], o.center_px[1], o.area_px, o.bright_stripes, o.duty_ratio, o.stripe_period_rows,
             o.confidence, float(o.touches_border), o.radius_px) for o in detect_leds(img, rolling_axis=axis)]


def _match(labels: list, dets: list) -> tuple[list, int]:
    """Pair labels with detections, nearest first, one-to-one, within each label's radius.

    Returns ``(pairs, n_spurious)`` with ``pairs[k]`` the detection index of label k or None.
    """
    cand = []
    for li, lab in enumerate(labels):
        for di, d in enumerate(dets):
            dist = math.hypot(d[0] - lab["u"], d[1] - lab["v"])
            if dist <= lab["r"]:
                cand.append((dist, li, di))
    cand.sort()
    pairs, used = [None] * len(labels), set()
    for dist, li, di in cand:
        if pairs[li] is None and di not in used:
            pairs[li] = di
            used.add(di)
    return pairs, len(dets) - len(used)


def extract_features(dataset: str | Path, *, workers: int = 1, cache: bool = True,
                     progress: bool = True) -> FeatureTable:
    """Detect the LEDs of every frame of a dataset and pair them with their labels.

    Parameters
    ----------
    dataset : path
        A dataset folder written by ``vlp-sim dataset`` (``card.json``, ``frames/``, ``labels/``).
    workers : int
        Processes running the detector (1: in this process). Detection is about
        5 ms per 2048 x 1536 frame here; PNG decoding costs as much again.
    cache : bool
        Read and write ``DATASET/led_id_features.npz``, valid while the SHA-256 of
        ``card.json`` and of the detector's source are unchanged. An unwritable
        dataset folder only costs the cache.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    FeatureTable
        One row per labelled visible LED (missed ones included, ``detected`` false).
    """
    ds = Path(dataset)
    card, card_sha = _load_card(ds)
    key = {"schema": _CACHE_SCHEMA, "card_sha256": card_sha, "detector_sha256": _detector_digest()}
    cpath = ds / _CACHE_NAME
    if cache and cpath.exists():
        try:
            t = FeatureTable.load(cpath)
            if t.meta.get("cache_key") == key:
                return t
        except VlpSimError:
            pass  # a damaged cache is rebuilt
    frames = _read_csv(ds / "labels" / "frames.csv")
    leds = _read_csv(ds / "labels" / "leds.csv")
    axis = card.get("config", {}).get("scene", {}).get("camera", {}).get("rolling_axis", "rows")
    by_frame: dict[int, list] = {}
    try:
        for r in leds:
            u0, u1, v0, v1 = (float(r[k]) for k in ("bbox_u0", "bbox_u1", "bbox_v0", "bbox_v1"))
            by_frame.setdefault(int(r["frame"]), []).append({
                "u": float(r["u_px"]), "v": float(r["v_px"]), "r": max(0.5 * max(u1 - u0, v1 - v0), 3.0), "row": r})
        for f in frames:
            if not re.fullmatch(r"frames/[0-9]+\.png", f["file"]):
                raise ValueError(f"frame file {f['file']!r} is not frames/NNNNNN.png")
            int(f["frame"]), int(f["pose_index"]), float(f["z_m"])
        for r in leds:
            int(r["slot"]), int(r["led_id"]), bool(int(r["fully_visible"]))
            float(r["distance_m"]), float(r["depth_m"])
        tasks = [(ds / f["file"], axis) for f in frames]
    except (KeyError, TypeError, ValueError) as exc:
        raise VlpSimError(f"{ds / 'labels'}: damaged label tables ({type(exc).__name__}: {exc}); "
                          f"`vlp-sim validate {ds}` lists what differs") from None
    for p, _ in tasks:
        if not p.is_file():
            raise VlpSimError(f"{p}: missing frame (dataset incomplete? `vlp-sim validate {ds}`)")
    bar = Progress(len(tasks), f"features {card.get('name', ds.name)}", "frame", enabled=progress)
    try:
        if workers <= 1:
            results = []
            for t in tasks:
                results.append(_detect_frame(t))
                bar.update()
        else:
            from .executor import process_pool

            # Spawned workers that watch this process and are stopped on Ctrl-C or an error.
            with process_pool(workers) as ex:
                results = []
                for r in ex.map(_detect_frame, tasks, chunksize=16):
                    results.append(r)
                    bar.update()
    finally:
        bar.close()

    rows = {k: [] for k in ("frame", "pose_index", "slot", "led_id", "detected", "fully_visible", "z_m",
                            "distance_m", "depth_m", "label_u_px", "label_v_px", "match_px", *_OBS_FIELDS)}
    spurious = []
    for f, dets in zip(frames, results):
        fi = int(f["frame"])
        labs = by_frame.get(fi, [])
        pairs, n_sp = _match(labs, dets)
        spurious.append(n_sp)
        for lab, di in zip(labs, pairs):
            r = lab["row"]
            rows["frame"].append(fi)
            rows["pose_index"].append(int(f["pose_index"]))
            rows["slot"].append(int(r["slot"]))
            rows["led_id"].append(int(r["led_id"]))
            rows["fully_visible"].append(bool(int(r["fully_visible"])))
            rows["z_m"].append(float(f["z_m"]))
            rows["distance_m"].append(float(r["distance_m"]))
            rows["depth_m"].append(float(r["depth_m"]))
            rows["label_u_px"].append(lab["u"])
            rows["label_v_px"].append(lab["v"])
            rows["detected"].append(di is not None)
            d = dets[di] if di is not None else (math.nan,) * len(_OBS_FIELDS)
            rows["match_px"].append(math.hypot(d[0] - lab["u"], d[1] - lab["v"]) if di is not None else math.nan)
            for k, val in zip(_OBS_FIELDS, d):
                rows[k].append(val)
    ints = {"frame", "pose_index", "slot", "led_id"}
    cols = {k: np.asarray(v, dtype=np.int64 if k in ints else bool if k in ("detected", "fully_visible") else float)
            for k, v in rows.items()}
    sp = np.asarray(spurious, int)
    meta = {"dataset": card.get("name", ds.name), "path": str(ds), "card_sha256": card_sha,
            "config_digest": card.get("config_digest"), "codebook": _card_codebook(card), "rolling_axis": axis,
            "frames": len(frames), "spurious": int(sp.sum()),
            "frames_with_spurious": int(np.count_nonzero(sp)), "cache_key": key}
    table = FeatureTable(cols, meta)
    if cache:
        try:
            table.save(cpath)
        except (OSError, VlpSimError) as exc:
            print(f"note: feature cache not written ({exc})", file=sys.stderr)
    return table
