"""A finished dataset's tables, COCO file and card, assembled from its shard manifests.

Folder layout::

    DIR/config.json              resolved config + its hash (written first)
    DIR/frames/000123.png        camera output (8 or MSB-aligned 16 bit)
    DIR/frames/000123.json       full labels of the frame
    DIR/frames/000123.exr        linear radiance (when write_exr)
    DIR/shards/00007.json        manifest: frames, files with SHA-256, table rows
    DIR/labels/frames.csv        one row per frame
    DIR/labels/leds.csv          one row per LED seen in a frame
    DIR/labels/coco.json         COCO boxes (category = LED-ID)
    DIR/card.json                the dataset card (no timing: byte-stable)
    DIR/timing.json              wall time, frames per second, workers, backend
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

from .. import backend
from ..io import atomic_write_bytes, json_bytes
from .config import DatasetConfig, load_dataset_config
from .plan import FRAME_COLUMNS, LED_COLUMNS, run_dataset_shard
from .shards import DATASET_SCHEMA, dataset_integrity, execute_shards, load_manifests, seal_card, sha256_hex

__all__ = ["finalize_dataset", "generate_dataset", "FIELDS"]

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
    "frames/NNNNNN.json": "full labels: camera (K px, dist, row_time_s, exposure_s), pose (position_m, yaw/roll/"
                          "pitch_deg, R_world_from_camera), leds[] (pixel px, bbox px, phase_s, ...)",
    "labels/frames.csv": {c: u for c, u in zip(FRAME_COLUMNS, [
        "int", "int", "int", "path", "m", "m", "m", "deg", "deg", "deg", "s", "count", "int"])},
    "labels/leds.csv": {c: u for c, u in zip(LED_COLUMNS, [
        "int", "int (LED's position in the scene file)", "int", "px", "px", "px", "px", "px", "px", "0/1",
        "m (map)", "m (map)", "m (map)", "m (as rendered)", "m", "m", "m (along optical axis)", "m", "Hz", "1",
        "s", "rows"])},
    "labels/coco.json": "COCO detection format: bbox [x, y, w, h] px (clipped to the image), category_id = LED-ID",
    "pixel convention": "OpenCV: pixel (0, 0) centred at (0.0, 0.0), u right, v down",
}


def finalize_dataset(out: Path, cfg: DatasetConfig, timing: dict) -> dict:
    """Assemble the tables, COCO file and card from the shard manifests."""
    ms = load_manifests(out, cfg)
    frame_rows = [r for m in ms for r in m["frame_rows"]]
    led_rows = [r for m in ms for r in m["led_rows"]]
    tables = {
        "labels/frames.csv": _csv_bytes(FRAME_COLUMNS, frame_rows),
        "labels/leds.csv": _csv_bytes(LED_COLUMNS, led_rows),
    }
    W, H = cfg.scene.camera.width, cfg.scene.camera.height
    ids = cfg.codebook.ids if cfg.codebook is not None else sorted(led.id for led in cfg.scene.leds)
    coco = {"info": {"description": f"vlp_sim dataset {cfg.name}", "version": str(DATASET_SCHEMA)},
            "images": [{"id": r[0], "file_name": r[3], "width": W, "height": H} for r in frame_rows],
            "categories": [{"id": i, "name": f"led_{i}"} for i in ids], "annotations": []}
    for k, r in enumerate(led_rows):
        u0, v0, u1, v1 = r[5:9]
        x0, y0 = max(u0, -0.5), max(v0, -0.5)
        x1, y1 = min(u1, W - 0.5), min(v1, H - 0.5)
        coco["annotations"].append({"id": k + 1, "image_id": r[0], "category_id": r[2],
                                    "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0),
                                    "iscrowd": 0})
    tables["labels/coco.json"] = json_bytes(coco)
    for rel, data in tables.items():
        atomic_write_bytes(out / rel, data)
    card = {
        "schema": DATASET_SCHEMA, "kind": "vlp_sim dataset", "name": cfg.name, "source_config": cfg.path.name,
        "config_digest": cfg.digest(), "config": cfg.resolved(), "root_seed": cfg.seed,
        "versions": backend.versions(),
        "counts": {"frames": cfg.frames, "poses": cfg.n_poses, "shards": cfg.n_shards,
                   "led_observations": len(led_rows),
                   "frames_without_visible_led": sum(1 for r in frame_rows if r[11] == 0)},
        "fields": FIELDS,
        "tables": {rel: {"sha256": sha256_hex(data), "size": len(data)} for rel, data in tables.items()},
        "decode": "cv2.imread(path, cv2.IMREAD_UNCHANGED); labels via json; tables via csv (floats in repr form)",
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
    config : path or DatasetConfig
        The dataset config.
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
    cfg = config if isinstance(config, DatasetConfig) else load_dataset_config(config)
    out = Path(out)
    timing = execute_shards(cfg, out, run_dataset_shard, "dataset", workers or cfg.workers,
                            scheduler if scheduler is not None else cfg.scheduler,
                            scheduler_timeout_s=scheduler_timeout_s)
    return finalize_dataset(out, cfg, timing)
