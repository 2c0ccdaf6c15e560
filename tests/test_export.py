"""Dataset outputs in their ecosystems' conventions: COCO (checked with pycocotools), the card, JSON Schemas."""
from __future__ import annotations

import contextlib
import io
import json

import cv2
import numpy as np
import pytest

from vlp_sim.data.config import load_dataset_config
from vlp_sim.data.export import clip_polygon, coco_result, finalize_dataset, polygon_area
from vlp_sim.resources import schema
from vlp_sim.vlp.classifier import LedIdClassifier
from vlp_sim.vlp.detection import detect_leds

from helpers import ROOT, SMOKE

pycocotools = pytest.importorskip("pycocotools")
jsonschema = pytest.importorskip("jsonschema")
from pycocotools.coco import COCO  # noqa: E402
from pycocotools.cocoeval import COCOeval  # noqa: E402

# pycocotools 2.0.x's mask decoding still calls np.array(..., copy=False) on NumPy 2.
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


def _quiet_coco(path) -> COCO:
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def _bbox_stats(gt: COCO, results: list, use_cats: bool = True) -> np.ndarray:
    with contextlib.redirect_stdout(io.StringIO()):
        ev = COCOeval(gt, gt.loadRes(results), "bbox")
        ev.params.useCats = int(use_cats)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev.stats


def test_coco_follows_the_convention(smoke_dataset):
    coco = json.loads((smoke_dataset / "labels" / "coco.json").read_text())
    assert {"year", "version", "description", "date_created"} <= set(coco["info"])
    assert coco["licenses"] and {"id", "name", "url"} <= set(coco["licenses"][0])
    assert all(c["supercategory"] == "led" for c in coco["categories"])
    W, H = coco["images"][0]["width"], coco["images"][0]["height"]
    leds = {(int(r.split(",")[0]), int(r.split(",")[1])): r.split(",")
            for r in (smoke_dataset / "labels" / "leds.csv").read_text().splitlines()[1:]}
    assert len(coco["annotations"]) == len(leds) == 16
    clipped = 0
    for a in coco["annotations"]:
        x, y, w, h = a["bbox"]
        # Edge origin and clipping: every box inside [0, W] x [0, H].
        assert 0.0 <= x and 0.0 <= y and x + w <= W + 1e-9 and y + h <= H + 1e-9
        poly = np.asarray(a["segmentation"][0]).reshape(-1, 2)
        assert len(poly) >= 3
        assert poly.min(axis=0) == pytest.approx([x, y]) and poly.max(axis=0) == pytest.approx([x + w, y + h])
        # The area is the outline's (an ellipse: pi/4 of its box when nothing is cut), not the box's.
        assert a["area"] == pytest.approx(polygon_area(poly))
        clipped += int(a["area"] < 0.78 * w * h)
        assert a["area"] < w * h
    assert clipped == 2  # frames 6 and 7 (one pose) cut an LED at the bottom border (leds.csv bbox_v1 > H - 0.5)


def test_coco_boxes_are_the_labels_shifted_by_half_a_pixel(smoke_dataset):
    coco = json.loads((smoke_dataset / "labels" / "coco.json").read_text())
    import csv
    rows = list(csv.DictReader((smoke_dataset / "labels" / "leds.csv").open()))
    W, H = 640, 480
    for a, r in zip(coco["annotations"], rows):
        u0, v0, u1, v1 = (float(r[k]) for k in ("bbox_u0", "bbox_v0", "bbox_u1", "bbox_v1"))
        if u0 >= -0.5 and v0 >= -0.5 and u1 <= W - 0.5 and v1 <= H - 0.5:
            assert a["bbox"] == pytest.approx([u0 + 0.5, v0 + 0.5, u1 - u0, v1 - v0], abs=1e-9)


def test_pycocotools_loads_it_and_perfect_detections_score_ap_1(smoke_dataset):
    gt = _quiet_coco(smoke_dataset / "labels" / "coco.json")
    perfect = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
               for a in gt.dataset["annotations"]]
    assert _bbox_stats(gt, perfect)[0] == pytest.approx(1.0)
    # pycocotools' own rasterisation of the polygons agrees with `area` (to 1 %).
    for a in gt.dataset["annotations"]:
        assert gt.annToMask(a).sum() == pytest.approx(a["area"], rel=0.01)
    # Shifting every box by a full box width must break it: the metric is not blind.
    shifted = [dict(r, bbox=[r["bbox"][0] + r["bbox"][2], *r["bbox"][1:]]) for r in perfect]
    assert _bbox_stats(gt, shifted)[0] < 0.01


def test_our_detector_on_the_smoke_dataset_measured_ap(smoke_dataset):
    """detect_leds + the shipped 12-ID model (models/codebook_12.json) through COCOeval.

    Measured: class-agnostic AP 0.961 (AP50 1.0); by LED-ID AP 0.836 (AP50 0.857), the
    gap being two ID errors of the shipped model on these 16 LEDs.
    """
    gt = _quiet_coco(smoke_dataset / "labels" / "coco.json")
    clf = LedIdClassifier.load(ROOT / "models" / "codebook_12.json")
    results = []
    for img in gt.dataset["images"]:
        obs = detect_leds(cv2.imread(str(smoke_dataset / img["file_name"]), cv2.IMREAD_UNCHANGED))
        ids, conf = clf.predict_observations(obs, return_confidence=True)
        results += [coco_result(o, img["id"], i, max(c, 1e-3) * o.confidence) for o, i, c in zip(obs, ids, conf)]
    assert len(results) == 16
    agnostic = _bbox_stats(gt, results, use_cats=False)
    by_id = _bbox_stats(gt, results)
    assert agnostic[1] == pytest.approx(1.0) and agnostic[0] > 0.9
    assert 0.8 < by_id[0] < agnostic[0]


def test_clip_polygon():
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    assert polygon_area(clip_polygon(sq, 0.0, 0.0, 5.0, 5.0)) == pytest.approx(1.0)
    assert polygon_area(clip_polygon(sq, -5.0, -5.0, 5.0, 5.0)) == pytest.approx(4.0)
    assert len(clip_polygon(sq, 2.0, 2.0, 3.0, 3.0)) == 0


def test_card_carries_description_licence_citation_creator_date_splits(smoke_copy, tmp_path, monkeypatch):
    text = SMOKE.read_text().replace('name = "smoke"', 'name = "smoke"\ndescription = "eight small frames"')
    text += '\n[card]\nlicence = "CC0-1.0"\ncreator = "A. Researcher"\ndate = "2024-05-06"\nsplit = "train"\n'
    cfg_path = tmp_path / "cfg.toml"
    cfg_path.write_text(text)
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    card = finalize_dataset(smoke_copy, load_dataset_config(cfg_path), {})
    assert card["description"] == "eight small frames"
    assert card["licence"]["spdx"] == "CC0-1.0" and card["creator"] == "A. Researcher"
    assert card["date"] == "2024-05-06" and "[card]" in card["date_source"]
    assert any("Guan" in c["text"] and c["doi"] == "10.3390/app9061238" for c in card["citation"])
    assert any("vlp_sim" in c["text"] for c in card["citation"])
    assert card["splits"] == {"train": {"frames": [0, 8], "poses": 4, "split_further_by": card["splits"]["train"]
                                        ["split_further_by"]}}
    assert card["fields"]["labels/leds.csv"]["u_px"] == "px" and card["fields"]["labels/coco.json"]["area"]
    coco = json.loads((smoke_copy / "labels" / "coco.json").read_text())
    assert coco["info"]["year"] == 2024 and coco["licenses"][0]["name"] == "CC0-1.0"
    assert coco["info"]["description"] == "eight small frames"
    # SOURCE_DATE_EPOCH wins, and the same inputs give the same bytes.
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    c1 = finalize_dataset(smoke_copy, load_dataset_config(cfg_path), {})
    b1 = (smoke_copy / "card.json").read_bytes()
    c2 = finalize_dataset(smoke_copy, load_dataset_config(cfg_path), {})
    assert c1["date"] == c2["date"] == "2023-11-14" and (smoke_copy / "card.json").read_bytes() == b1


@pytest.mark.parametrize("bad,msg", [('date = "14 May"', "YYYY-MM-DD"), ('licence = "my licence"', "SPDX"),
                                     ('colour = "red"', "unknown key")])
def test_bad_card_table_is_one_clear_error(tmp_path, bad, msg):
    from vlp_sim.errors import ConfigError

    p = tmp_path / "c.toml"
    p.write_text(SMOKE.read_text() + f"\n[card]\n{bad}\n")
    with pytest.raises(ConfigError, match=msg):
        load_dataset_config(p)


def _validate(doc, name):
    jsonschema.validate(doc, schema(name), cls=jsonschema.Draft202012Validator)


def test_outputs_validate_against_the_shipped_schemas(smoke_dataset, tmp_path):
    for name in ("frame", "card", "model"):
        jsonschema.Draft202012Validator.check_schema(schema(name))
    _validate(json.loads((smoke_dataset / "card.json").read_text()), "card")
    for p in sorted((smoke_dataset / "frames").glob("*.json")):
        _validate(json.loads(p.read_text()), "frame")
    for p in sorted((ROOT / "models").glob("*.json")):
        _validate(json.loads(p.read_text()), "model")
    # A freshly trained model too, and the schemas are not vacuous: a broken file fails.
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(0, 1, (20, 3)), rng.normal(4, 1, (20, 3))])
    m = LedIdClassifier("lda", "paper").fit(X, [1] * 20 + [2] * 20).save(tmp_path / "m.json")
    doc = json.loads(m.read_text())
    _validate(doc, "model")
    doc["payload"]["model"] = "rbf"
    with pytest.raises(jsonschema.ValidationError):
        _validate(doc, "model")
    lab = json.loads((smoke_dataset / "frames" / "000000.json").read_text())
    del lab["leds"][0]["pixel"]
    with pytest.raises(jsonschema.ValidationError):
        _validate(lab, "frame")
    with pytest.raises(Exception, match="no schema named"):
        schema("nope")
