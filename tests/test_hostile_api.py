"""Hostile calls of the public API: wrong objects give TypeError/ValueError/VlpSimError naming the argument.

Issue 10 item 7: never an AttributeError (or any other exception) from deep
inside. Covers every function and class exported by ``vlp_sim``.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import vlp_sim as v
from vlp_sim.errors import VlpSimError

from helpers import PAPER_SCENE

ALLOWED = (VlpSimError, TypeError, ValueError)


@pytest.fixture(scope="module")
def scene():
    return v.load_scene(PAPER_SCENE)


def _calls(scene):
    pose = v.Pose(np.zeros(3))
    cam = scene.camera
    lm = scene.led_map()
    img = np.zeros((20, 20), np.uint8)
    obs = [(1, (1.0, 2.0)), (2, (50.0, 60.0))]
    fix = v.solve_pose(obs, lm, cam)
    return {
        # name: (call, word the message must contain)
        "render_frame(None, pose)": (lambda: v.render_frame(None, pose), "scene"),
        "render_frame(path, pose)": (lambda: v.render_frame(str(PAPER_SCENE), pose), "scene"),
        "render_frame(scene, None)": (lambda: v.render_frame(scene, None), "pose"),
        "render_frame(scene, tuple)": (lambda: v.render_frame(scene, (0, 0, 0)), "pose"),
        "render_frame(seed=-1)": (lambda: v.render_frame(scene, pose, seed=-1), "seed"),
        "render_frame(seed=1.5)": (lambda: v.render_frame(scene, pose, seed=1.5), "seed"),
        "render_frame(phases=list)": (lambda: v.render_frame(scene, pose, phases=[1]), "phases"),
        "render_frame(phases nan)": (lambda: v.render_frame(scene, pose, phases={1: float("nan")}), "phases"),
        "render_frame(renderer=3)": (lambda: v.render_frame(scene, pose, renderer=3), "renderer"),
        "FrameRenderer(None)": (lambda: v.FrameRenderer(None), "scene"),
        "FrameRenderer(scene, variant=3)": (lambda: v.FrameRenderer(scene, variant=3), "variant"),
        "solve_pose(obs, None, cam)": (lambda: v.solve_pose(obs, None, cam), "led_map"),
        "solve_pose(obs, list, cam)": (lambda: v.solve_pose(obs, [1, 2], cam), "led_map"),
        "solve_pose(obs, map, None)": (lambda: v.solve_pose(obs, lm, None), "camera"),
        "solve_pose(obs, map, scene)": (lambda: v.solve_pose(obs, lm, scene), "camera"),
        "solve_pose(nan camera)": (lambda: v.solve_pose(obs, lm, cam.replace(fx=float("nan"))), "camera"),
        "solve_pose(method=3)": (lambda: v.solve_pose(obs, lm, cam, method=3), "method"),
        "solve_pose_batch(None map)": (lambda: v.solve_pose_batch([obs], None, cam), "led_map"),
        "solve_exact_batch(bad shape)": (lambda: v.solve_exact_batch([[1]], [[1]], lm, cam), "ids"),
        "project_residual(None)": (lambda: v.project_residual(None, obs, lm, cam), "fix"),
        "project_residual(camera=None)": (lambda: v.project_residual(fix, obs, lm, None), "camera"),
        "generate_dataset(123, out)": (lambda: v.generate_dataset(123, "/tmp/x"), "config"),
        "generate_dataset(cfg, None)": (lambda: v.generate_dataset("smoke.toml", None), "out"),
        "generate_dataset(workers=0)": (lambda: v.generate_dataset("smoke.toml", "/tmp/x", workers=0), "workers"),
        "load_scene(None)": (lambda: v.load_scene(None), "path"),
        "load_scene(123)": (lambda: v.load_scene(123), "path"),
        "load_scene('')": (lambda: v.load_scene(""), "scene"),
        "load_codebook(None)": (lambda: v.load_codebook(None), "path"),
        "load_dataset_config(None)": (lambda: v.load_dataset_config(None), "path"),
        "load_experiment(3.0)": (lambda: v.load_experiment(3.0), "path"),
        "run_experiment(None, out)": (lambda: v.run_experiment(None, "/tmp/x"), "exp"),
        "validate_dataset(None)": (lambda: v.validate_dataset(None), "path"),
        "read_image(None)": (lambda: v.read_image(None), "path"),
        "read_image(array)": (lambda: v.read_image(img), "path"),
        "LedIdClassifier.load(None)": (lambda: v.LedIdClassifier.load(None), "path"),
        "locate(None, scene)": (lambda: v.locate(None, scene), "image"),
        "locate(img, None)": (lambda: v.locate(img, None), "scene"),
        "locate(img, 'paper_rig')": (lambda: v.locate(img, "paper_rig"), "scene"),
        "locate(img, scene, model=3)": (lambda: v.locate(img, scene, model=3), "model"),
        "locate(method='x')": (lambda: v.locate(img, scene, method="x"), "method"),
        "locate(gravity='up')": (lambda: v.locate(img, scene, gravity="up"), "gravity"),
        "locate(gravity=(nan, 0))": (lambda: v.locate(img, scene, gravity=(float("nan"), 0)), "gravity"),
        "locate_detailed(camera=1)": (lambda: v.locate_detailed(img, scene, camera=1), "camera"),
        "locate_detailed(min_confidence=2)": (lambda: v.locate_detailed(img, scene, min_confidence=2), "min_confidence"),
        "detect_leds(None)": (lambda: v.detect_leds(None), "image"),
        "detect_leds('x')": (lambda: v.detect_leds("x"), "image"),
        "Pose(None)": (lambda: v.Pose(None), ""),
        "Pose(nan)": (lambda: v.Pose(np.array([np.nan, 0, 0])), "finite"),
        "Pose.from_degrees('a')": (lambda: v.Pose.from_degrees("a", 0, 0, 0), ""),
        "Fix('ok', None)": (lambda: v.Fix("ok", None, None, None), "finite"),
        "Fix(status='maybe')": (lambda: v.Fix("maybe", None, None, None), "status"),
        "scene.replace(camera=None)": (lambda: scene.replace(camera=None), "camera"),
        "scene.replace(camera=Camera(None...))": (lambda: scene.replace(camera=v.Camera(None, None, None, None, None,
                                                                                           None)), "width"),
        "scene.replace(leds=())": (lambda: scene.replace(leds=()), "leds"),
        "scene.replace(sensor='x')": (lambda: scene.replace(sensor="x"), "sensor"),
    }




def _names():
    return list(_calls(v.load_scene(PAPER_SCENE)).keys())


@pytest.mark.parametrize("name", _names())
def test_bad_argument_gives_a_clear_error(scene, name):
    call, word = _calls(scene)[name]
    with pytest.raises(ALLOWED) as e:
        call()
    msg = str(e.value)
    assert "\n" not in msg
    assert word in msg, msg


def test_renderer_methods_check_their_arguments(scene):
    fr = v.FrameRenderer(scene)
    with pytest.raises(TypeError, match="pose"):
        fr.bases(None)
    with pytest.raises(TypeError, match="bases"):
        fr.frame(None)
    with pytest.raises(VlpSimError, match="camera"):
        fr.bases(v.Pose(np.zeros(3)), camera=scene.camera.replace(fx=-1.0))
    with pytest.raises(TypeError, match="camera"):
        fr.bases(v.Pose(np.zeros(3)), camera="cam")
    with pytest.raises(VlpSimError, match="64 MP"):
        fr.bases(v.Pose(np.zeros(3)), camera=scene.camera.replace(width=20000, height=20000))


OBJECTS = st.one_of(st.none(), st.integers(), st.floats(), st.text(max_size=5), st.binary(max_size=5),
                    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(),
                                                                         max_size=2),
                    st.just(object()), st.just(np.zeros(3)), st.just(np.zeros((4, 4), np.uint8)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["solve_pose", "locate", "load_scene", "read_image", "validate_dataset", "render_frame",
                        "generate_dataset", "project_residual", "detect_leds", "load_codebook"]),
       st.integers(0, 2), OBJECTS)
def test_property_random_objects_in_any_argument(scene, tmp_path, fn, slot, obj):
    """Any argument replaced by a random object: an allowed error (or a result), never anything else."""
    pose = v.Pose(np.array([0.0, 0.0, 0.1]))
    good = {
        "solve_pose": [[(1, (900.0, 700.0)), (2, (1100.0, 800.0))], scene.led_map(), scene.camera],
        "locate": [np.zeros((32, 32), np.uint8), scene, None],
        "load_scene": [str(PAPER_SCENE)],
        "read_image": [str(tmp_path / "none.png")],
        "validate_dataset": [str(tmp_path)],
        "render_frame": [None, pose, 0],       # scene deliberately wrong: never renders
        "generate_dataset": [123, str(tmp_path / "o")],
        "project_residual": [None, [], scene.led_map(), scene.camera],
        "detect_leds": [np.zeros((8, 8), np.uint8)],
        "load_codebook": [str(tmp_path / "none.toml")],
    }[fn]
    args = list(good)
    args[min(slot, len(args) - 1)] = obj
    try:
        getattr(v, fn)(*args)
    except ALLOWED as exc:
        assert "\n" not in str(exc)


@pytest.mark.parametrize("fn", ["read_image", "load_codebook"])
def test_line_breaks_in_a_file_name_stay_out_of_the_one_line_error(fn, tmp_path):
    # Hypothesis found it: a missing file named "\n" gave the two-line "\n: file not found".
    with pytest.raises(VlpSimError) as info:
        getattr(v, fn)(str(tmp_path / "a\nb\r.png"))
    assert "\n" not in str(info.value) and "\r" not in str(info.value) and "a\\nb\\r.png" in str(info.value)


def test_validation_report_lines_stay_one_line_with_line_breaks_in_names(tmp_path):
    lines = v.validate_dataset(str(tmp_path / "x\ny"))
    assert lines == [f"{tmp_path}/x\\ny: not a folder"]
