"""A finished dataset's tables, COCO file and card, assembled from its shard manifests.

Folder layout::

    DIR/config.json              resolved config + its hash (written first)
    DIR/frames/000123.png        camera output (8 or MSB-aligned 16 bit)
    DIR/frames/000123.json       full labels of the frame
    DIR/frames/000123.exr        linear radiance (when write_exr)
    DIR/shards/00007.json        manifest: frames, files with SHA-256, table rows
    DIR/labels/frames.csv        one row per frame
    DIR/labels/leds.csv          one row per LED seen in a frame
    DIR/labels/coco.json         COCO boxes and outlines (category = LED-ID; COCO's edge origin)
    DIR/card.json                the dataset card: description, licence, citation, creator, date,
                                 splits, counts, every field's units (no timing: byte-stable)
    DIR/timing.json              wall time, frames per second, workers, backend
"""
from __future__ import annotations

import csv
import datetime
import io
import os
from pathlib import Path

import numpy as np

from .. import backend
from ..errors import VlpSimError
from ..io import atomic_write_bytes, json_bytes
from ..resources import is_name, shipped
from .config import DatasetConfig, load_dataset_config
from .plan import FRAME_COLUMNS, LED_COLUMNS, pose_spec, run_dataset_shard
from .shards import DATASET_SCHEMA, dataset_integrity, execute_shards, load_manifests, seal_card, sha256_hex

__all__ = ["finalize_dataset", "generate_dataset", "coco_document", "coco_result", "card_date", "clip_polygon",
           "polygon_area", "FIELDS", "CITATION"]

def _csv_bytes(columns: list, rows: list) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(x) if isinstance(x, float) else x for x in r])
    return buf.getvalue().encode()


FIELDS = {
    "frames/NNNNNN.png": "camera output, (H, W) uint8 ADC codes, or uint16 holding MSB-aligned codes when "
                         "sensor.adc_bits > 8 (code = value >> (16 - adc_bits))",
    "frames/NNNNNN.exr": "linear radiance before the sensor, (H, W) float32, channel Y, scene units (LED = 1)",
    "frames/NNNNNN.json": {
        "camera.K": "px (OpenCV intrinsics)", "camera.dist": "1 (k1, k2, p1, p2, k3)", "camera.row_time_s": "s",
        "camera.exposure_s": "s", "camera.frame_start_s": "s", "pose.position_m": "m (world)",
        "pose.yaw_deg": "deg", "pose.roll_deg": "deg", "pose.pitch_deg": "deg",
        "pose.R_world_from_camera": "1 (columns: camera X right, Y down, Z optical axis)",
        "leds[].position_m": "m (the map)", "leds[].true_position_m": "m (as rendered)", "leds[].diameter_m": "m",
        "leds[].pixel": "px (projected centre)", "leds[].bbox": "px [u0, v0, u1, v1] of the projected rim",
        "leds[].depth_m": "m (along the optical axis)", "leds[].distance_m": "m", "leds[].frequency_hz": "Hz",
        "leds[].duty": "1", "leds[].phase_s": "s", "leds[].stripe_period_rows": "readout lines",
        "schema": "frame.schema.json in vlp_sim/schemas/"},
    "labels/frames.csv": {c: u for c, u in zip(FRAME_COLUMNS, [
        "int", "int", "int", "path", "m", "m", "m", "deg", "deg", "deg", "s", "count", "int"])},
    "labels/leds.csv": {c: u for c, u in zip(LED_COLUMNS, [
        "int", "int (LED's position in the scene file)", "int", "px", "px", "px", "px", "px", "px", "0/1",
        "m (map)", "m (map)", "m (map)", "m (as rendered)", "m", "m", "m (along optical axis)", "m", "Hz", "1",
        "s", "rows"])},
    "labels/coco.json": {
        "bbox": "px [x, y, w, h], COCO's edge origin (the first pixel is [0, 0, 1, 1]), clipped to the image",
        "area": "px^2, of the luminaire's projected outline inside the image (not of the box)",
        "segmentation": "px, one polygon: the projected rim (72 points) clipped to the image, edge origin",
        "category_id": "LED-ID"},
    "pixel convention": "OpenCV: pixel (0, 0) centred at (0.0, 0.0), u right, v down (labels, tables); "
                        "COCO's edge origin (u + 0.5, v + 0.5) in labels/coco.json only",
}

#: What a dataset asks to be cited with: the rig and method it reproduces, and the software.
CITATION = [
    {"what": "the rig and positioning method the shipped scenes reproduce",
     "text": "W. Guan, X. Zhang, Y. Wu, Z. Xie, J. Li, J. Zheng. High Precision Indoor Visible Light Positioning "
             "Algorithm Based on Double LEDs Using CMOS Image Sensor. Applied Sciences 9(6):1238, 2019.",
     "doi": "10.3390/app9061238"},
    {"what": "the simulator that generated the data",
     "text": "vlp_sim {version}: a physically based rolling-shutter simulator and dataset generator for "
             "image-sensor visible light positioning (MIT licence)."},
]


def clip_polygon(poly: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """Clip a polygon (n, 2) to the rectangle [x0, x1] x [y0, y1] (Sutherland-Hodgman); may return (0, 2)."""
    pts = [tuple(p) for p in np.asarray(poly, float)]
    for axis, bound, keep_above in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if not pts:
            break
        out = []
        for k, cur in enumerate(pts):
            prev = pts[k - 1]
            cin = cur[axis] >= bound if keep_above else cur[axis] <= bound
            pin = prev[axis] >= bound if keep_above else prev[axis] <= bound
            if cin != pin:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                cross = [prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])]
                cross[axis] = bound
                out.append(tuple(cross))
            if cin:
                out.append(cur)
        pts = out
    return np.asarray(pts, float).reshape(-1, 2)


def polygon_area(poly: np.ndarray) -> float:
    """Area of a simple polygon (n, 2) by the shoelace formula."""
    p = np.asarray(poly, float)
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def card_date(cfg: DatasetConfig) -> tuple:
    """The card's date (``YYYY-MM-DD`` or None) and where it came from.

    ``SOURCE_DATE_EPOCH`` (seconds since 1970, UTC; the reproducible-builds
    convention) wins, then the config's ``[card] date``; otherwise the dataset is
    undated. Never the clock: the same config and seed must give the same bytes.
    """
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch:
        try:
            when = datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc)
        except (ValueError, OverflowError, OSError):
            raise VlpSimError(f"SOURCE_DATE_EPOCH must be whole seconds since 1970, got {epoch!r}") from None
        return when.date().isoformat(), "SOURCE_DATE_EPOCH"
    if cfg.card.get("date"):
        return cfg.card["date"], "[card] date of the config"
    return None, "undated: set [card] date in the config or SOURCE_DATE_EPOCH"


def coco_document(cfg: DatasetConfig, frame_rows: list, led_rows: list) -> tuple:
    """The COCO detection file of a dataset, and the number of labelled LEDs it leaves out.

    Boxes and polygons use COCO's edge origin (pixel (0, 0) covers [0, 1) x [0, 1)),
    i.e. our pixel-centre coordinates + 0.5, and are clipped to the image. The
    polygon is the luminaire's rim, projected with the camera and pose it was
    rendered with (:func:`vlp_sim.data.plan.pose_spec`); ``area`` is that
    polygon's area inside the image. An LED whose box touches the image but whose
    outline does not (a corner case) gets no annotation.
    """
    from ..version import __version__

    W, H = cfg.scene.camera.width, cfg.scene.camera.height
    ids = cfg.codebook.ids if cfg.codebook is not None else sorted(led.id for led in cfg.scene.leds)
    date, _ = card_date(cfg)
    licence = cfg.card.get("licence", "CC-BY-4.0")
    description = cfg.raw.get("description") or f"vlp_sim dataset {cfg.name}"
    coco = {
        "info": {"description": description, "version": str(DATASET_SCHEMA), "year": int(date[:4]) if date else None,
                 "date_created": date, "contributor": cfg.card.get("creator") or f"vlp_sim {__version__}",
                 "url": ""},
        "licenses": [{"id": 1, "name": licence, "url": f"https://spdx.org/licenses/{licence}.html"}],
        "images": [{"id": r[0], "file_name": r[3], "width": W, "height": H, "license": 1,
                    "date_captured": date} for r in frame_rows],
        "categories": [{"id": i, "name": f"led_{i}", "supercategory": "led"} for i in ids],
        "annotations": [],
    }
    specs: dict = {}
    skipped = 0
    for r in led_rows:
        frame, slot = r[0], r[1]
        p = frame // cfg.frames_per_pose
        spec = specs.get(p)
        if spec is None:
            specs.clear()
            spec = specs[p] = pose_spec(cfg, p)
        led = spec.leds[slot]
        rim = spec.camera.project(led.outline(), spec.pose)
        poly = clip_polygon(rim, -0.5, -0.5, W - 0.5, H - 0.5) + 0.5
        area = polygon_area(poly)
        if area <= 0.0:
            skipped += 1
            continue
        x0, y0 = poly.min(axis=0)
        x1, y1 = poly.max(axis=0)
        coco["annotations"].append({
            "id": len(coco["annotations"]) + 1, "image_id": frame, "category_id": r[2],
            "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)], "area": area,
            "segmentation": [[float(v) for v in poly.ravel()]], "iscrowd": 0})
    return coco, skipped


def coco_result(observation, image_id: int, category_id: int, score: float) -> dict:
    """A detection (:class:`vlp_sim.vlp.detection.LedObservation`) as a COCO result entry.

    The observation's ``bbox`` holds inclusive pixel indices ``(u0, v0, u1, v1)``;
    pixel u covers [u, u + 1) in COCO's edge origin, hence ``w = u1 - u0 + 1``.
    """
    u0, v0, u1, v1 = (float(b) for b in observation.bbox)
    return {"image_id": int(image_id), "category_id": int(category_id), "bbox": [u0, v0, u1 - u0 + 1, v1 - v0 + 1],
            "score": float(score)}


def finalize_dataset(out: Path, cfg: DatasetConfig, timing: dict) -> dict:
    """Assemble the tables, COCO file and card from the shard manifests."""
    from ..version import __version__

    ms = load_manifests(out, cfg)
    frame_rows = [r for m in ms for r in m["frame_rows"]]
    led_rows = [r for m in ms for r in m["led_rows"]]
    tables = {
        "labels/frames.csv": _csv_bytes(FRAME_COLUMNS, frame_rows),
        "labels/leds.csv": _csv_bytes(LED_COLUMNS, led_rows),
    }
    coco, coco_skipped = coco_document(cfg, frame_rows, led_rows)
    tables["labels/coco.json"] = json_bytes(coco)
    for rel, data in tables.items():
        atomic_write_bytes(out / rel, data)
    date, date_source = card_date(cfg)
    licence = cfg.card.get("licence", "CC-BY-4.0")
    card = {
        "schema": DATASET_SCHEMA, "kind": "vlp_sim dataset", "name": cfg.name, "source_config": cfg.path.name,
        "description": cfg.raw.get("description", ""),
        "licence": {"spdx": licence, "url": f"https://spdx.org/licenses/{licence}.html"},
        "creator": cfg.card.get("creator") or f"vlp_sim {__version__}",
        "date": date, "date_source": date_source,
        "citation": [dict(c, text=c["text"].format(version=__version__)) for c in CITATION],
        "config_digest": cfg.digest(), "config": cfg.resolved(), "root_seed": cfg.seed,
        "versions": backend.versions(),
        "counts": {"frames": cfg.frames, "poses": cfg.n_poses, "shards": cfg.n_shards,
                   "led_observations": len(led_rows), "coco_annotations": len(coco["annotations"]),
                   "coco_outline_outside_image": coco_skipped,
                   "frames_without_visible_led": sum(1 for r in frame_rows if r[11] == 0)},
        "splits": {cfg.card.get("split", "all"): {
            "frames": [0, cfg.frames], "poses": cfg.n_poses,
            "split_further_by": "pose_index (frames of one pose share its Mitsuba bases: a split by frame "
                                "tests on near copies; `vlp-sim train --test-fraction` splits by pose)"}},
        "fields": FIELDS,
        "tables": {rel: {"sha256": sha256_hex(data), "size": len(data)} for rel, data in tables.items()},
        "decode": "cv2.imread(path, cv2.IMREAD_UNCHANGED); labels via json; tables via csv (floats in repr form)",
        "schemas": {"card.json": "card.schema.json", "frames/NNNNNN.json": "frame.schema.json",
                    "where": "vlp_sim/schemas/ in the installed package (vlp_sim.resources.schema)"},
        "integrity": dataset_integrity(out, cfg.n_shards),
    }
    atomic_write_bytes(out / "card.json", json_bytes(seal_card(card)))
    atomic_write_bytes(out / "timing.json", json_bytes(timing))
    return card


def generate_dataset(config: str | Path | DatasetConfig, out: str | Path, workers: int | None = None,
                     scheduler: str | None = None, scheduler_timeout_s: float | None = None) -> dict:
    """Generate (or resume) a dataset; return its card.

    Parameters
    ----------
    config : path, name or DatasetConfig
        The dataset config: a file, or the name of a shipped one (``smoke_dataset``).
    out : path
        Output folder (created; a folder holding a run of the same config is resumed).
    workers : int, optional
        Local worker processes (default: the config's ``run.workers``).
    scheduler : str, optional
        Dask scheduler address (default: the config's ``run.scheduler``).
    scheduler_timeout_s : float, optional
        Limit (s) on reaching the scheduler (default
        :data:`vlp_sim.data.executor.SCHEDULER_TIMEOUT_S`).

    Raises
    ------
    TypeError
        ``config`` is not a path or a DatasetConfig, ``out`` not a path, ``workers``
        not a positive integer.
    VlpSimError
        A bad config, an unwritable ``out``, an unreachable scheduler.
    """
    if not isinstance(config, (str, Path, DatasetConfig)):
        raise TypeError(f"generate_dataset: config must be a path or a DatasetConfig, got {type(config).__name__}")
    if not isinstance(out, (str, Path)):
        raise TypeError(f"generate_dataset: out must be a str or Path, got {type(out).__name__}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise TypeError(f"generate_dataset: workers must be an integer >= 1, got {workers!r}")
    if isinstance(config, str) and is_name(config, "experiments"):
        config = shipped("experiments", config)
    cfg = config if isinstance(config, DatasetConfig) else load_dataset_config(config)
    out = Path(out)
    timing = execute_shards(cfg, out, run_dataset_shard, "dataset", workers or cfg.workers,
                            scheduler if scheduler is not None else cfg.scheduler,
                            scheduler_timeout_s=scheduler_timeout_s)
    return finalize_dataset(out, cfg, timing)
