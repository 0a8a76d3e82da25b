"""``padland eval vision --quick``: the files, the schema and sane values.

Truth comes from the renderer's projection of the pad's corners (services.eval.scenes), checked
here against the rendered image itself and against a hand calculation of the pinhole camera.
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from services.assets import DEFAULT_PAD_PATH, load_pad
from services.eval import scenes
from services.eval.vision import VisionOptions, evaluate
from services.sim.camera_model import Renderer
from tests.conftest import REPO

STATES = ("centroid_x_px", "centroid_y_px", "angle_deg", "width_px", "height_px")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("vision")
    lines = []
    data = evaluate(VisionOptions(pad=DEFAULT_PAD_PATH, out_dir=out, quick=True,
                                  progress=False), out=lines.append)
    return out, data, lines


def test_truth_is_the_pinhole_projection():
    # 1 m pad straight below at 2 m, pad x axis along the image x axis: by hand,
    # f = 320 / tan(1 rad) = 205.47 px, side = f * 1 / 2 = 102.7 px, centred at (320, 240).
    r = Renderer(load_pad(), 1.0, ground_seed=1)
    f_px = 320.0 / math.tan(1.0)
    # default mounting: image x = right (east for yaw 0), so the pad's x axis must point east
    truth = scenes.truth_for(r, scenes.vehicle_position(2.0), 0.0, np.zeros(3), math.pi / 2)
    np.testing.assert_allclose(truth.centroid_px, [320.0, 240.0], atol=1e-9)
    assert truth.width_px == pytest.approx(f_px / 2.0)
    assert truth.height_px == pytest.approx(f_px / 2.0)
    assert truth.theta_rad == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(truth.corners_px[0], [320 - f_px / 4, 240 - f_px / 4], atol=1e-9)


def test_the_pad_is_rendered_where_the_truth_says_and_pad_free_frames_have_none():
    r = Renderer(load_pad(), 1.0, ground_seed=1)
    with_pad = scenes.Scene(4.0, 0.2, 0.9, (0.3, -0.2))
    img_pad, truth = scenes.render_scene(r, with_pad)
    img_free, no_truth = scenes.render_scene(
        r, scenes.Scene(4.0, 0.2, 0.9, (0.3, -0.2), pad_in_scene=False))
    assert no_truth is None and truth is not None and scenes.in_image(truth, 640, 480)
    # Where the two renders differ is the pad: its bounding box is the truth quad's (the 0.5
    # coverage edge is anti-aliased over ~1 px).
    ys, xs = np.nonzero(np.any(img_pad != img_free, axis=2))
    lo, hi = truth.corners_px.min(axis=0), truth.corners_px.max(axis=0)
    assert abs(xs.min() - lo[0]) <= 1.5 and abs(xs.max() - hi[0]) <= 1.5
    assert abs(ys.min() - lo[1]) <= 1.5 and abs(ys.max() - hi[1]) <= 1.5
    dim = scenes.apply_photometric(img_pad, scenes.CONDITIONS[2], np.random.default_rng(0))
    assert dim.mean() < 0.4 * img_pad.mean()


def test_quick_run_writes_the_files_with_the_schema(quick_run):
    out, data, lines = quick_run
    on_disk = json.loads((out / "vision.json").read_text())
    assert on_disk == json.loads(json.dumps(data))
    for png in ("detection_vs_height.png", "errors_by_state.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert on_disk["pad"] == str(DEFAULT_PAD_PATH)
    assert on_disk["best"] in on_disk["backends"]
    base = on_disk["baseline"]
    assert 0.0 <= base["detection_rate"] <= 1.0
    assert base["ms_per_frame"]["p50"] <= base["ms_per_frame"]["p95"]
    for name, b in on_disk["backends"].items():
        assert 0.0 <= b["detection_rate"] <= 1.0, name
        assert 0.0 <= b["false_positive_rate"] <= 1.0, name
        assert set(b["detection_rate_by_height"]) == {"1", "3.5", "8"}
        for key in ("raw", "kalman"):
            assert set(STATES) <= set(b[key])
            for state in STATES:
                assert set(b[key][state]) >= {"mean", "std"}
        assert b["ms_per_frame"]["p50"] > 0.0
    assert any(line.startswith("| 3.5 m hover") for line in lines)  # the markdown table


def test_quick_run_values_are_sane(quick_run):
    _, data, _ = quick_run
    feature = data["backends"]["feature"]
    # Measured on the default pad (quick grid): nominal frames all found at 3.5 m, no false
    # positive on pad-free frames, every hover frame found.
    assert feature["by_condition"]["nominal"]["detection_rate_by_height"]["3.5"] == 1.0
    assert feature["false_positive_rate"] == 0.0
    assert feature["hover"]["detection_rate"] == 1.0
    best = data["backends"][data["best"]]
    assert best["detection_rate"] >= 0.95 and best["false_positive_rate"] == 0.0
    for name, b in data["backends"].items():
        if b["hover"]["detection_rate"] != 1.0:
            continue
        # Errors vs the renderer's truth are sub-pixel for the default pad at 3.5 m (measured
        # 0.3-0.8 px), and the tuned filter beats the original one on the angle (measured
        # ~0.15 vs ~1.1 deg: the original R trusted theta to 0.1 rad^2 in a rad model).
        assert b["kalman"]["centroid_x_px"]["mean"] < 1.5, name
        assert b["kalman"]["centroid_y_px"]["mean"] < 1.5, name
        assert b["kalman"]["angle_deg"]["mean"] < b["kalman_original_filter"]["angle_deg"]["mean"]
        assert b["hover"]["gate_acceptance_of_correct"] >= 0.99, name


def test_bad_pad_is_a_one_line_error_with_status_2(tmp_path):
    bad = tmp_path / "pad.png"
    bad.write_text("not an image")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "eval", "vision", "--pad",
                           str(bad), "--quick"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "could not be decoded" in proc.stderr
