"""LED-ID classification: fit/predict, model files (round trip, tampering, pickles), splits, CLI.

Synthetic feature tables stand in for rendered data where the test is about the
classifier; the smoke dataset (8 frames, ~5 s to render) exercises detection,
matching, caching and the two commands end to end.
"""
from __future__ import annotations

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from vlp_sim.data.features import FeatureTable, extract_features
from vlp_sim.study.led_id import evaluate_model, split_by_pose
from vlp_sim.vlp.classifier import LedIdClassifier
from vlp_sim.vlp.features import feature_names
from vlp_sim.cli import main
from vlp_sim.errors import VlpSimError
from vlp_sim.vlp.detection import LedObservation, detect_leds

from helpers import ROOT
ROW_TIME_S = 20e-6
# The 12-ID codebook's grid (led_profiles/codebook_12.toml): 3 frequencies x 4 duties.
FREQS = np.repeat([2000.0, 3000.0, 4000.0], 4)
DUTIES = np.tile([0.30, 0.45, 0.60, 0.75], 3)


def synthetic_observations(rng, n, depth_m=(1.7, 2.2), f_px=937.5, diameter_m=0.10, ids=range(1, 13)):
    """LedObservations as an ideal detector would report them, with the detector's measured spread.

    Radius from the pinhole model (f D / 2 depth); stripes = disc height / period,
    rounded either way by the random phase; period and duty with the 0.15 % and
    0.003 rms errors measured on rendered frames (results/led_id/README.md).
    """
    ids = np.asarray(list(ids))
    y = rng.choice(ids, n)
    depth = rng.uniform(*depth_m, n)
    obs = []
    for i, d in zip(y, depth):
        period = 1.0 / (FREQS[i - 1] * ROW_TIME_S)
        r = f_px * diameter_m / (2 * d)
        stripes = int(np.floor(2 * r / period + rng.random()))
        obs.append(LedObservation(
            center_px=(500.0, 500.0), bbox=(0, 0, 0, 0), area_px=float(np.pi * r * r * rng.normal(1, 0.01)),
            bright_stripes=max(stripes, 1), duty_ratio=float(DUTIES[i - 1] + rng.normal(0, 0.003)),
            stripe_period_rows=float(period * rng.normal(1, 0.0015)), confidence=0.95, touches_border=False,
            radius_px=float(r * rng.normal(1, 0.005))))
    return obs, y


def table_from(obs, y, pose):
    cols = {"frame": np.arange(len(y)), "pose_index": np.asarray(pose), "slot": np.zeros(len(y), int),
            "led_id": np.asarray(y), "detected": np.ones(len(y), bool), "fully_visible": np.ones(len(y), bool),
            "z_m": np.zeros(len(y)), "distance_m": np.full(len(y), 2.0), "label_u_px": np.zeros(len(y)),
            "label_v_px": np.zeros(len(y)), "match_px": np.zeros(len(y))}
    for k, attr in (("u_px", None), ("v_px", None), ("area_px", "area_px"), ("bright_stripes", "bright_stripes"),
                    ("duty_ratio", "duty_ratio"), ("stripe_period_rows", "stripe_period_rows"),
                    ("confidence", "confidence"), ("touches_border", "touches_border"), ("radius_px", "radius_px")):
        cols[k] = np.array([float(getattr(o, attr)) if attr else 0.0 for o in obs])
    return FeatureTable(cols, {"dataset": "synthetic", "codebook": {"name": "codebook_12"}})


@pytest.fixture(scope="module")
def synth():
    rng = np.random.default_rng(20190325)
    obs, y = synthetic_observations(rng, 1200)
    return obs, y


@pytest.fixture(scope="module")
def fitted(synth):
    obs, y = synth
    return {m: LedIdClassifier(model=m, features="extended").fit(obs[:800], y[:800]) for m in ("lda", "svm")}


# ----------------------------------------------------------------------- fit / predict


@pytest.mark.parametrize("model", ["lda", "svm"])
def test_extended_features_separate_the_12_id_grid(fitted, synth, model):
    obs, y = synth
    clf = fitted[model]
    # Period and duty errors are ~1/50 of the codebook's spacing: no error expected.
    assert clf.score(obs[800:], y[800:]) == 1.0
    assert clf.classes_.tolist() == list(range(1, 13))
    assert clf.info_["sklearn_agreement"] == 1.0  # numpy path == sklearn's Pipeline
    ids = clf.predict_observations(obs[800:810])
    assert isinstance(ids, list) and all(type(i) is int for i in ids) and ids == y[800:810].tolist()
    ids2, conf = clf.predict_observations(obs[800:810], return_confidence=True)
    assert ids2 == ids and all(0.0 <= c <= 1.0 for c in conf)
    X = np.stack([o.features("extended") for o in obs[800:900]])
    assert [clf.predict_one(x) for x in X] == clf.predict(X).tolist()
    assert np.median(clf.class_distance(X)) < 3.0


def test_paper_features_fail_out_of_range_extended_do_not():
    # Trained at the in-range depths, tested 0.8-1.4 m: area and stripe count move, period and duty stay.
    rng = np.random.default_rng(3)
    tr, ytr = synthetic_observations(rng, 1500)
    te, yte = synthetic_observations(rng, 600, depth_m=(0.8, 1.4))
    paper = LedIdClassifier("lda", "paper").fit(tr, ytr)
    ext = LedIdClassifier("lda", "extended").fit(tr, ytr)
    assert ext.score(te, yte) == 1.0
    assert paper.score(te, yte) < 0.8


def test_invariant_features_and_unmeasured_period(synth):
    obs, y = synth
    clf = LedIdClassifier("lda", "invariant").fit(obs[:800], y[:800])
    assert clf.feature_names_ == ("duty_ratio", "stripe_period_rows", "stripe_frequency_per_row", "period_measured")
    assert clf.score(obs[800:], y[800:]) == 1.0
    # An LED without a measured period lies outside everything the model saw: confidence 0.
    o = obs[800]
    blind = LedObservation(o.center_px, o.bbox, o.area_px, o.bright_stripes, o.duty_ratio, 0.0, 0.5, True,
                           o.radius_px)
    ids, conf = clf.predict_observations([o, blind], return_confidence=True)
    assert conf[0] > 0.99 and conf[1] == 0.0
    assert clf.class_distance([blind])[0] > 50 * clf.class_distance([o])[0]


def test_lda_probabilities_and_svm_confidence(fitted, synth):
    obs, _ = synth
    p = fitted["lda"].predict_proba(obs[800:850])
    assert p.shape == (50, 12) and np.allclose(p.sum(axis=1), 1.0)
    with pytest.raises(VlpSimError, match="LDA"):
        fitted["svm"].predict_proba(obs[:3])
    _, conf = fitted["svm"].confidence(obs[800:850])
    assert conf.min() >= 0.0 and conf.max() <= 1.0 and np.median(conf) == 1.0


def test_binary_model_and_empty_input():
    rng = np.random.default_rng(1)
    obs, y = synthetic_observations(rng, 200, ids=[1, 6])
    for m in ("lda", "svm"):
        clf = LedIdClassifier(m).fit(obs, y)
        assert clf.score(obs, y) == 1.0
        assert clf.predict_observations([]) == []
        assert clf.predict_one(obs[0].features("extended")) == int(y[0])


def test_is_a_scikit_learn_classifier(synth):
    """clone, cross_val_score and GridSearchCV take it like any estimator (fit(X, y) on a feature matrix)."""
    from sklearn.base import clone, is_classifier
    from sklearn.model_selection import GridSearchCV, cross_val_score

    obs, y = synth
    X = np.stack([o.features("extended") for o in obs[:600]])
    est = LedIdClassifier(model="svm", C=0.5)
    assert is_classifier(est)
    c = clone(est)
    assert c is not est and c.get_params() == est.get_params() and not hasattr(c, "coef_")
    assert "C=0.5" in repr(est) and "svm" in repr(est)
    scores = cross_val_score(LedIdClassifier(), X, y[:600], cv=3)
    assert scores.shape == (3,) and scores.min() == 1.0  # the 12-ID grid is separable (see above)
    # The paper's features at spread-out depths are not: the grid search (over feature kinds, so on
    # the observations themselves) must prefer the extended ones.
    gs = GridSearchCV(LedIdClassifier(), {"features": ["paper", "extended"], "model": ["lda", "svm"]}, cv=3)
    gs.fit(list(obs[:600]), y[:600])
    assert gs.best_params_["features"] == "extended" and gs.best_score_ == 1.0
    paper_scores = gs.cv_results_["mean_test_score"][np.asarray(gs.cv_results_["param_features"]) == "paper"]
    assert paper_scores.max() < 0.95
    with pytest.raises(ValueError, match="Invalid parameter"):
        est.set_params(kernel="rbf")


def test_report_metrics_are_scikit_learns():
    from vlp_sim.study.led_id import confusion, per_id_scores

    y = np.array([1, 1, 2, 2, 2, 3])
    p = np.array([1, 2, 2, 2, 1, 1])
    assert confusion(y, p, [1, 2, 3, 4]).tolist() == [[1, 1, 0, 0], [1, 2, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]]
    s = per_id_scores(y, p, [1, 2, 3, 4])
    assert s["1"] == {"support": 2, "predicted": 3, "precision": 1 / 3, "recall": 0.5}
    assert s["2"] == {"support": 3, "predicted": 3, "precision": 2 / 3, "recall": 2 / 3}
    assert s["3"] == {"support": 1, "predicted": 0, "precision": None, "recall": 0.0}
    assert s["4"] == {"support": 0, "predicted": 0, "precision": None, "recall": None}
    assert confusion(np.zeros(0, int), np.zeros(0, int), [1, 2]).tolist() == [[0, 0], [0, 0]]


def test_bad_inputs_are_reported():
    with pytest.raises(VlpSimError, match="model must be"):
        LedIdClassifier(model="rbf").fit(np.zeros((4, 7)), [1, 1, 2, 2])
    with pytest.raises(VlpSimError, match="features must be"):
        feature_names("fourier")
    with pytest.raises(VlpSimError, match="at least two"):
        LedIdClassifier().fit(np.ones((4, 7)), [1, 1, 1, 1])
    with pytest.raises(VlpSimError, match="not fitted"):
        LedIdClassifier().predict(np.zeros((1, 7)))
    clf = LedIdClassifier("lda", "paper").fit(np.array([[1.0, 2, 0.3], [1.1, 2, 0.31], [5, 4, 0.7], [5.1, 4, 0.72]]),
                                              [1, 1, 2, 2])
    with pytest.raises(VlpSimError, match="3 'paper' features"):
        clf.predict(np.zeros((2, 7)))
    with pytest.raises(VlpSimError, match="NaN"):
        clf.predict(np.array([[np.nan, 1, 1]]))


# ------------------------------------------------------------------------- model files


@pytest.mark.parametrize("model", ["lda", "svm"])
def test_model_round_trip_gives_identical_predictions(fitted, synth, model, tmp_path):
    obs, _ = synth
    clf = fitted[model]
    p = clf.save(tmp_path / "m.json")
    back = LedIdClassifier.load(p)
    X = np.stack([o.features("extended") for o in obs])
    assert np.array_equal(back.decision_function(X), clf.decision_function(X))
    assert np.array_equal(back.predict(X), clf.predict(X))
    assert np.array_equal(back.confidence(X)[1], clf.confidence(X)[1])
    assert back.get_params() == clf.get_params()
    assert back.info_["versions"]["sklearn"]
    # Saving the loaded model reproduces the file byte for byte.
    assert back.save(tmp_path / "again.json").read_bytes() == p.read_bytes()


def test_tampered_or_garbage_model_is_refused(fitted, tmp_path):
    p = fitted["lda"].save(tmp_path / "m.json")
    doc = json.loads(p.read_text())
    doc["payload"]["decision"]["intercept"][0] += 1.0
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(VlpSimError, match="SHA-256 does not match"):
        LedIdClassifier.load(bad)

    cases = {
        "garbage.json": (b"\x00\x01garbage", "not a vlp_sim JSON model"),
        "truncated.json": (p.read_bytes()[:200], "not a vlp_sim JSON model"),
        "other.json": (b'{"format": "something-else"}', "not a vlp_sim LED-ID model"),
        "nan.json": (p.read_text().replace('"schema": 1', '"schema": NaN').encode(), "non-finite"),
        "zip.joblib": (b"PK\x03\x04rest", "binary archive"),
    }
    for name, (data, msg) in cases.items():
        f = tmp_path / name
        f.write_bytes(data)
        with pytest.raises(VlpSimError, match=msg):
            LedIdClassifier.load(f)
    with pytest.raises(VlpSimError, match="file not found"):
        LedIdClassifier.load(tmp_path / "nope.json")

    # A consistent checksum does not make a malformed payload loadable.
    from vlp_sim.io import json_bytes
    import hashlib
    doc = json.loads(p.read_text())
    doc["payload"]["scaler"]["mean"] = doc["payload"]["scaler"]["mean"][:2]
    doc["payload_sha256"] = hashlib.sha256(json_bytes(doc["payload"])).hexdigest()
    bad.write_text(json.dumps(doc))
    with pytest.raises(VlpSimError, match="malformed payload.*scaler.mean"):
        LedIdClassifier.load(bad)


class _Boom:
    """Unpickling this would create the file named by the global ``SENTINEL``."""

    def __reduce__(self):
        return (open, (SENTINEL, "w"))


SENTINEL = ""


@pytest.mark.parametrize("protocol", [0, 2, pickle.HIGHEST_PROTOCOL])
def test_pickle_file_is_refused_without_running_it(fitted, tmp_path, protocol):
    global SENTINEL
    SENTINEL = str(tmp_path / "pwned")
    for obj, name in ((fitted["lda"], "model.pkl"), (_Boom(), "evil.json")):
        f = tmp_path / name
        f.write_bytes(pickle.dumps(obj, protocol=protocol))
        with pytest.raises(VlpSimError, match="pickle"):
            LedIdClassifier.load(f)
    assert not Path(SENTINEL).exists()


# ------------------------------------------------------------------------------ splits


def test_split_by_pose_keeps_poses_apart():
    rng = np.random.default_rng(5)
    pose = np.repeat(np.arange(50), rng.integers(1, 17, 50))
    tr, te = split_by_pose(pose, 0.3, seed=2)
    assert len(tr) + len(te) == len(pose) and not set(tr) & set(te)
    assert not set(pose[tr]) & set(pose[te])
    assert len(set(pose[te])) == 15  # 30 % of the 50 poses
    assert np.array_equal(split_by_pose(pose, 0.3, seed=2)[1], te)
    with pytest.raises(VlpSimError, match="test-fraction"):
        split_by_pose(pose, 1.5)
    with pytest.raises(VlpSimError, match="two poses"):
        split_by_pose(np.zeros(10, int), 0.5)


def test_evaluate_writes_sane_report(fitted, synth, tmp_path):
    obs, y = synth
    tab = table_from(obs[800:], y[800:], np.arange(400) // 8)
    s = evaluate_model(fitted["lda"], tab, tmp_path / "ev")
    assert s["accuracy"] == 1.0 and s["errors"] == 0 and s["counts"]["detected"] == 400
    assert sum(map(sum, s["confusion"]["rows_true_cols_predicted"])) == 400
    assert all(v["precision"] == 1.0 and v["recall"] == 1.0 for v in s["per_id"].values())
    for f in ("metrics.json", "confusion.png", "accuracy_vs_height.png", "predictions.csv"):
        assert (tmp_path / "ev" / f).stat().st_size > 100
    assert cv2.imread(str(tmp_path / "ev" / "confusion.png")) is not None


# ------------------------------------------------------------------ smoke dataset, CLI


@pytest.fixture(scope="module")
def smoke(smoke_dataset, tmp_path_factory) -> Path:
    """A copy of the session's smoke dataset (feature extraction writes its cache into it)."""
    import shutil

    out = tmp_path_factory.mktemp("smoke_id") / "ds"
    shutil.copytree(smoke_dataset, out)
    return out


def test_feature_extraction_matches_every_smoke_led_and_caches(smoke):
    t = extract_features(smoke, progress=False)
    card = json.loads((smoke / "card.json").read_text())
    assert len(t) == card["counts"]["led_observations"] == 16
    assert t.detected.all() and np.nanmax(t.columns["match_px"]) < 1.0
    # The detector measures the stripe period the labels give (1 / (f T_row)).
    import csv
    lab = {(int(r["frame"]), int(r["slot"])): float(r["stripe_period_rows"])
           for r in csv.DictReader((smoke / "labels" / "leds.csv").open())}
    want = np.array([lab[(f, s)] for f, s in zip(t.columns["frame"], t.columns["slot"])])
    m = t.columns["stripe_period_rows"] > 0
    # Every LED wholly inside the frame has its period measured (two are cut by the border).
    assert m[t.columns["fully_visible"]].all() and m.sum() >= 12
    assert np.allclose(t.columns["stripe_period_rows"][m], want[m], rtol=0.01)
    assert (smoke / "led_id_features.npz").exists()
    again = extract_features(smoke, progress=False)
    assert again.meta["cache_key"] == t.meta["cache_key"]
    assert all(np.array_equal(again.columns[k], t.columns[k], equal_nan=True) for k in t.columns)
    assert set(t.columns["pose_index"].tolist()) == {0, 1, 2, 3}


def test_cli_train_and_evaluate_on_smoke(smoke, tmp_path, capsys):
    model = tmp_path / "m.json"
    assert main(["train", str(smoke), "--features", "extended", "--model", "lda", "--out", str(model)]) == 0
    clf = LedIdClassifier.load(model)
    assert clf.info_["card_sha256"] == extract_features(smoke, progress=False).meta["card_sha256"]
    assert clf.codebook["name"] == "codebook_12"
    out = tmp_path / "ev"
    assert main(["evaluate-id", str(model), str(smoke), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "accuracy" in err
    s = json.loads((out / "metrics.json").read_text())
    # On its own training frames (that is all this says): every one of the 16 LEDs right.
    assert s["accuracy"] == 1.0 and s["counts"]["detected"] == 16 and s["errors"] == 0
    assert (out / "confusion.png").exists() and (out / "predictions.csv").exists()
    assert "precision" in (out / "classification_report.txt").read_text()

    # Held out: the shipped 12-ID model, trained on other data, on these frames. Measured:
    # 14 of 16 right (two IDs of this set fall between the model's training heights).
    assert main(["evaluate-id", "codebook_12", str(smoke), "--out", str(tmp_path / "ev12")]) == 0
    s12 = json.loads((tmp_path / "ev12" / "metrics.json").read_text())
    assert s12["counts"]["detected"] == 16 and s12["accuracy"] >= 0.8
    assert sum(map(sum, s12["confusion"]["rows_true_cols_predicted"])) == 16
    assert sum(v["support"] for v in s12["per_id"].values()) == 16

    # On a real frame: detect, then identify: the two LEDs the labels say are there.
    img = cv2.imread(str(smoke / "frames" / "000000.png"), cv2.IMREAD_UNCHANGED)
    dets = detect_leds(img)
    labels = json.loads((smoke / "frames" / "000000.json").read_text())
    want = [min((led for led in labels["leds"] if led["visible"]),
                key=lambda led: np.hypot(led["pixel"][0] - d.center_px[0], led["pixel"][1] - d.center_px[1]))["id"]
            for d in dets]
    assert len(dets) == 2 and clf.predict_observations(dets) == want

    # SVM with a held-out split by pose.
    assert main(["train", str(smoke), "--model", "svm", "--test-fraction", "0.5",
                 "--out", str(tmp_path / "s.json")]) == 0
    assert LedIdClassifier.load(tmp_path / "s.json").info_["held_out"]["poses"] == 2


def test_cli_refuses_pickle_and_reports_one_line(smoke, tmp_path, capsys):
    f = tmp_path / "model.pkl"
    f.write_bytes(pickle.dumps({"coef": [1, 2]}))
    assert main(["evaluate-id", str(f), str(smoke), "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pickle" in err and err.startswith("vlp-sim evaluate-id: error:")
    assert main(["train", str(tmp_path), "--out", str(tmp_path / "x.json")]) == 2
    assert "card.json" in capsys.readouterr().err


def test_shipped_paper_rig_model_loads():
    p = ROOT / "models" / "paper_rig.json"
    if not p.exists():
        pytest.skip("models/paper_rig.json not generated yet (scripts/run_led_id.py)")
    clf = LedIdClassifier.load(p)
    assert clf.classes_.tolist() == [1, 2] and clf.codebook["name"] == "paper_rig"
    assert clf.info_["z_range_m"][1] > 1.0 and clf.info_["train_accuracy"] == 1.0
    # IDs 1 = 2 kHz / 50 % (25-row stripes), 2 = 3 kHz / 30 % (16.7 rows), at the in-range size.
    obs = [LedObservation((0.0, 0.0), (0, 0, 0, 0), 1800.0, 2, 0.5, 25.0, 0.95, False, 24.0),
           LedObservation((0.0, 0.0), (0, 0, 0, 0), 1800.0, 3, 0.3, 16.67, 0.95, False, 24.0)]
    assert clf.predict_observations(obs) == [1, 2]
