"""LED-ID by frequency (vlp/decoder.py) and row-time calibration (vlp/row_time.py), on synthetic input."""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.cli import main
from vlp_sim.sim.led import Codebook, LedProfile
from vlp_sim.vlp.decoder import FrequencyDecoder, is_frequency_only, measured_frequency
from vlp_sim.vlp.row_time import fit_row_time

from helpers import PAPER_SCENE, ROOT

T_ROW = 1 / 47540


@dataclass(frozen=True)
class Obs:
    """The fields of an LedObservation the decoder reads (period_std_rows as issue 8 adds it)."""

    stripe_period_rows: float
    duty_ratio: float = 0.5
    period_std_rows: float | None = None
    modulated: bool | None = None


def _book(freqs, duties=None):
    duties = duties or [0.5] * len(freqs)
    return Codebook("t", {i + 1: LedProfile(i + 1, f, d) for i, (f, d) in enumerate(zip(freqs, duties))})


def _obs(f_hz, rel_off=0.0, se_rel=0.002, **kw):
    P = 1.0 / (f_hz * (1 + rel_off) * T_ROW)
    return Obs(P, period_std_rows=se_rel * P, **kw)


CHANDELIER = _book([2000, 3000, 4000, 5000])


def test_identifies_each_frequency_and_tolerates_drive_offsets():
    dec = FrequencyDecoder(CHANDELIER, T_ROW)
    for k, f in enumerate([2000, 3000, 4000, 5000], start=1):
        for off in (0.0, 0.01, -0.015, 0.025):       # the chandelier's lamps run ~1 % off nominal
            d = dec.decode(_obs(f, off))
            assert d.status == "identified" and d.led_id == k, (f, off, d)
            assert d.error_rel == pytest.approx(off, abs=1e-9)
            assert d.confidence > 0.999 and d.margin_sigma > 10
            assert d.frequency_se_hz == pytest.approx(0.002 * d.frequency_hz, rel=1e-6)


@pytest.mark.parametrize("off", [0.05, -0.06, 0.12])
def test_refuses_frequencies_not_in_the_codebook(off):
    d = FrequencyDecoder(CHANDELIER, T_ROW).decode(_obs(3000, off))
    assert d.status == "refused" and not d.identified and d.confidence == 0.0
    assert "tolerance" in d.reason and "3000" in d.reason


def test_unmodulated_lamps_are_never_identified():
    dec = FrequencyDecoder(CHANDELIER, T_ROW)
    for o in (Obs(0.0), Obs(float("nan")), _obs(3000, modulated=False)):
        d = dec.decode(o)
        assert d.status == "unmodulated" and d.led_id is None and d.frequency_hz is None
        assert json.dumps(d.to_dict(), allow_nan=False)


def test_confidence_falls_with_the_margin_between_close_entries():
    """A real codebook's frequencies may be a few % apart: between two entries 3 % apart the
    match is ambiguous; at an entry it is confident; the margin is in units of sigma."""
    dec = FrequencyDecoder(_book([3000, 3090]), T_ROW, tolerance=0.03)
    at = dec.decode(_obs(3000, se_rel=0.001))
    mid = dec.decode(_obs(3045, se_rel=0.001))
    assert at.status == "identified" and at.led_id == 1
    assert mid.status == "ambiguous" and 0.45 < mid.confidence < 0.55 and abs(mid.margin_sigma) < 0.1
    confs = [dec.decode(_obs(3000 + d, se_rel=0.001)).confidence for d in (0, 10, 20, 30, 40)]
    assert all(a > b for a, b in zip(confs, confs[1:]))


def test_uncertain_period_is_refused():
    d = FrequencyDecoder(CHANDELIER, T_ROW).decode(_obs(3000, se_rel=0.05))
    assert d.status == "refused" and "less certain" in d.reason


def test_fallback_uncertainty_without_period_std():
    f, se = measured_frequency(Obs(1.0 / (3000 * T_ROW)), T_ROW)
    assert f == pytest.approx(3000) and se == pytest.approx(30.0)       # FALLBACK_PERIOD_REL_SE = 1 %
    f, se = measured_frequency(Obs(1.0 / (3000 * T_ROW), period_std_rows=0.0), T_ROW)
    assert se == pytest.approx(30.0)                                      # 0.0: not measured
    P = 1.0 / (3000 * T_ROW)
    f, se = measured_frequency(Obs(P, period_std_rows=0.003 * P), T_ROW, T_ROW * 0.004)
    assert se == pytest.approx(3000 * 0.005, rel=1e-6)                    # 0.3 % and 0.4 % in quadrature


def test_duty_decides_where_a_frequency_carries_several():
    book = v.load_codebook(ROOT / "led_profiles" / "codebook_12.toml")
    assert not is_frequency_only(book)
    dec = FrequencyDecoder(book, 2e-5)
    assert dec.uses_duty
    for p in book.profiles.values():
        P = 1.0 / (p.frequency_hz * 2e-5)
        d = dec.decode(Obs(P, duty_ratio=p.duty, period_std_rows=0.002 * P))
        assert d.led_id == p.id and d.status == "identified", (p, d)


def test_frequency_only_codebooks():
    assert is_frequency_only(v.load_codebook(ROOT / "led_profiles" / "luxapose_test_rig.toml"))
    assert is_frequency_only(v.load_codebook(ROOT / "led_profiles" / "paper_rig.toml"))
    manchester = Codebook("m", {1: LedProfile(1, 1000.0, 0.5, "1011")})
    assert not is_frequency_only(manchester)
    with pytest.raises(v.VlpSimError, match="Manchester"):
        FrequencyDecoder(manchester, T_ROW)
    for kw in ({"tolerance": 0.0}, {"tolerance": 0.7}, {"min_confidence": 2.0}, {"row_time_se_s": -1.0}):
        with pytest.raises(v.VlpSimError):
            FrequencyDecoder(CHANDELIER, T_ROW, **kw)


def test_locate_refuses_leds_whose_frequencies_are_not_in_the_codebook(paper_scene, paper_renderer):
    """Frames of the 2 and 3 kHz rig located against a codebook of 7 and 9 kHz: no fix, a reason."""
    pose = v.Pose.from_degrees(-0.1, 0.1, 0.2, 30.0)
    frame = paper_renderer.frame(paper_renderer.bases(pose, seed=5), seed=5)
    other = paper_scene.replace(codebook=_book([7000.0, 9000.0]))
    res = v.locate_detailed(frame.codes, other)
    assert res.id_method == "frequency" and not res.fix.ok
    assert "no LED identified" in res.fix.reason and "2000 Hz" in res.fix.reason
    good = v.locate_detailed(frame.codes, paper_scene)
    assert good.fix.ok and sorted(good.fix.leds_used) == [1, 2]
    assert [d["led_id"] for d in good.leds()] == [d.led_id for d in good.decoded]
    assert all(abs(d["frequency_error_rel"]) < 0.01 for d in good.leds())


# ----------------------------------------------------------------------------- row time

def _periods(freqs, T, rng, rel_noise=0.003, extra=()):
    out = []
    for f in freqs:
        P = 1.0 / (f * T) * (1 + rel_noise * rng.standard_normal())
        out.append((P, rel_noise * P, {"true_hz": f}))
    for P in extra:
        out.append((P, 0.01 * P, {"true_hz": None}))
    rng.shuffle(out)
    return out


def test_row_time_from_unlabelled_leds(rng):
    T = 21.03e-6
    freqs = [2000, 2500, 3000, 3500, 4000]
    fit = fit_row_time(_periods([3000, 4000, 3500, 2000, 4000, 3000], T, rng, extra=[7.7]), freqs)
    assert fit.ok and not fit.ambiguous
    assert abs(fit.row_time_s / T - 1) < 3 * fit.row_time_se_s / T + 1e-12
    assert fit.row_time_se_s / T < 0.003
    assert len(fit.leds) == 6 and len(fit.unmatched) == 1
    assert all(led["frequency_hz"] == led["true_hz"] for led in fit.leds)
    assert json.dumps(fit.to_dict(), allow_nan=False)


def test_row_time_scatter_widens_the_error(rng):
    """Drives 2 % off nominal scatter more than the stated 0.3 %: the Birge ratio says so
    and widens the standard error."""
    T = 18e-6
    per = [(1.0 / (f * (1 + off) * T), 0.003 / (f * (1 + off) * T), {}) for f, off in
           ((2000, 0.02), (3000, -0.02), (4000, 0.015), (5000, -0.01))]
    fit = fit_row_time(per, [2000, 3000, 4000, 5000])
    assert fit.ok and fit.birge_ratio > 3
    assert abs(fit.row_time_s / T - 1) < 3 * fit.row_time_se_s / T


def test_row_time_needs_two_leds_and_says_when_ambiguous(rng):
    T = 20e-6
    one = fit_row_time(_periods([3000], T, rng), [2000, 3000])
    assert not one.ok and "need at least 2" in one.reason
    # 2 and 4 kHz LEDs against {1, 2, 4, 8} kHz: T and 2 T (or T / 2) explain both equally.
    alias = fit_row_time(_periods([2000, 4000], T, rng, rel_noise=0.0), [1000, 2000, 4000, 8000])
    assert alias.ok and alias.ambiguous and alias.alternatives
    alt_T = sorted(a["row_time_s"] for a in alias.alternatives)
    assert any(abs(t / (2 * T) - 1) < 1e-6 or abs(t / (T / 2) - 1) < 1e-6 for t in alt_T)
    none = fit_row_time(_periods([2000, 3000], T, rng), [2000, 3000], row_time_range_s=(1e-6, 5e-6))
    assert not none.ok and "no row time" in none.reason
    for bad in ([], [0.0], [-5.0]):
        with pytest.raises(v.VlpSimError):
            fit_row_time(_periods([2000, 3000], T, rng), bad)


def test_calibrate_row_time_cli_on_a_render(paper_renderer, tmp_path, capsys):
    pose = v.Pose.from_degrees(0.05, -0.05, 0.3, 10.0)
    frame = paper_renderer.frame(paper_renderer.bases(pose, seed=2), seed=2)
    p = frame.save(tmp_path)["png"]
    rc = main(["calibrate-row-time", str(p), "--frequencies", "3000,2000", "--rolling-axis", "rows"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["status"] == "ok" and out["leds_used"] == 2
    assert abs(out["row_time_s"] / 2e-5 - 1) < 0.01
    rc = main(["calibrate-row-time", str(p), "--frequencies", "7000,9000"])
    cap = capsys.readouterr()
    assert rc == 1 and json.loads(cap.out)["status"] == "failed" and "no estimate" in cap.err
    rc = main(["calibrate-row-time", str(p), "--frequencies", "2000,abc"])
    assert rc == 2 and "--frequencies" in capsys.readouterr().err
    rc = main(["calibrate-row-time", str(p), "--frequencies", "2000,3000", "--camera", "lumia_1020"])
    err = capsys.readouterr().err
    assert rc == 2 and "2048 x 1536" in err and "4352 x 7712" in err


def test_locate_cli_frequency_model(paper_renderer, tmp_path, capsys):
    pose = v.Pose.from_degrees(0.1, 0.2, 0.1, 200.0)
    frame = paper_renderer.frame(paper_renderer.bases(pose, seed=4), seed=4)
    p = frame.save(tmp_path)["png"]
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE), "--model", "frequency"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["id_method"] == "frequency" and out["status"] == "ok"
    assert np.allclose(out["position_m"], pose.position_m, atol=0.005)
    assert {"leds", "ambiguous", "alternatives", "time_stages_s", "leds_identified"} <= set(out)
    assert sorted(d["led_id"] for d in out["leds"] if d["used"]) == [1, 2]
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE), "--model", str(ROOT / "models" / "paper_rig.json")])
    out2 = json.loads(capsys.readouterr().out)
    assert rc == 0 and out2["id_method"] == "classifier" and set(out2) == set(out)
    from test_real_photos_locate import LOCATE_KEYS
    assert set(out) == LOCATE_KEYS
