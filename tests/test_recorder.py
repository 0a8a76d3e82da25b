"""Recording, plots and replay, from one complete landing run with ``padland up --out DIR``.

The expected message counts come from the services' own final counters (their status), the
pad's quad from the detector's observations; replay re-runs the real detector and tracker
processes on the recorded frames and must give the recorded observations again.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from schemas import Observation, TrackState, keys
from services.recorder.mcap_file import channel_counts, read
from services.sim.scenario import scenario
from tests.conftest import REPO, Router

WALL_LIMIT_S = 1100  # [s] only to end a hung run: a loaded 2-core machine takes minutes
pytestmark = pytest.mark.timeout(1200)  # the module's landing runs in the first test's time
RESYNC_S = 2.0  # [s] services.runtime.clock's default resync_s (PADLAND sim clock guard)
V = "uav1"  # the vehicle padland up flies (compose default)
DEFAULT_CAMERA = scenario("default").camera  # the camera padland up flies by default


def _topic(stream: tuple[str, str], vehicle: str = V) -> str:
    return keys.stream_key(vehicle, stream)


@pytest.fixture(scope="module")
def landing(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("landing")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=WALL_LIMIT_S)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["landed"], proc.stdout[-3000:]
    return summary | {"_dir": out, "_stdout": proc.stdout}


def test_recording_has_a_channel_per_key_with_the_services_counts(landing: dict) -> None:
    path = Path(landing["recording"]["path"])
    assert landing["recording"]["dropped"] == 0
    counts = channel_counts(path)
    svc = landing["services"]
    # Each data key has its channel with what its publisher says it published, but for the
    # first few, which can be published before the recorder's subscription (declared before
    # the router exists) has reached the publisher through the router (measured 1-17, the
    # gateway's 30 Hz telemetry most).
    def missed(published: int, *topics: str) -> int:
        return published - sum(counts[_topic(t)] for t in topics)

    assert counts[_topic(keys.OBSERVATION)] > 100
    for published, topics in ((svc["detector"]["published"], (keys.OBSERVATION,)),
                              (svc["tracker"]["published"], (keys.TRACK_STATE,)),
                              (svc["controller"]["published"], (keys.SETPOINT,)),
                              (svc["gateway"]["published"], (keys.TELEMETRY, keys.SETPOINT_SENT))):
        assert 0 <= missed(published, *topics) <= 60, (topics, published)  # 2 s at 30 Hz
    assert 0 <= svc["sim"]["frames"] - counts[_topic(keys.FRAME)] <= 10
    assert 0 <= missed(svc["sim"]["published"], keys.FRAME, keys.GROUND_TRUTH,
                       keys.SIM_CLOCK) <= 30, svc["sim"]["published"]
    for service in ("router", "detector", "tracker", "controller", "gateway", "sim"):
        assert counts[keys.status_key(V, service)] > 0, service
    # Foxglove's channels: one annotation set per observation, an image calibration per frame.
    assert counts[_topic(keys.OBSERVATION) + "/annotations"] == counts[_topic(keys.OBSERVATION)]
    assert counts[_topic(keys.FRAME) + "/calibration"] == counts[_topic(keys.FRAME)]


def test_recording_reads_back_with_schemas_images_and_annotations(landing: dict) -> None:
    path = Path(landing["recording"]["path"])
    schemas: dict[str, str] = {}
    quads: dict[int, list] = {}
    observations: dict[int, Observation] = {}
    frame = None
    for rec in read(path, [_topic(keys.FRAME), _topic(keys.OBSERVATION),
                           _topic(keys.OBSERVATION) + "/annotations",
                           _topic(keys.GROUND_TRUTH) + "/vehicle_pose", "/tf"]):
        schemas[rec.topic] = rec.schema
        if rec.topic == _topic(keys.OBSERVATION):
            obs = Observation.model_validate(rec.message)
            observations[obs.header.stamp_ns] = obs
        elif rec.topic.endswith("/annotations") and rec.message.points:
            quads[rec.message.timestamp.ToNanoseconds()] = [
                (p.x, p.y) for p in rec.message.points[0].points]
        elif rec.topic == _topic(keys.FRAME) and frame is None:
            frame = rec.message
    assert schemas == {_topic(keys.FRAME): "foxglove.RawImage",
                       _topic(keys.OBSERVATION): "padland.Observation",
                       _topic(keys.OBSERVATION) + "/annotations": "foxglove.ImageAnnotations",
                       _topic(keys.GROUND_TRUTH) + "/vehicle_pose": "foxglove.PoseInFrame",
                       "/tf": "foxglove.FrameTransform"}
    assert frame is not None and (frame.width, frame.height, frame.encoding) == (640, 480, "bgr8")
    assert len(frame.data) == 640 * 480 * 3
    # The calibration carries the frame's lens (padland up flies the default scenario's).
    lens = DEFAULT_CAMERA.distortion
    calibration = next(rec.message for rec in read(path, [_topic(keys.FRAME) + "/calibration"]))
    assert calibration.distortion_model == "plumb_bob"
    assert list(calibration.D) == pytest.approx(list(lens) + [0.0] * (5 - len(lens)))
    assert any(lens)
    # The drawn quad is the detector's: same corners, for every valid observation.
    valid = {s: o for s, o in observations.items() if o.valid}
    assert len(valid) > 100 and set(quads) == set(valid)
    for stamp, obs in valid.items():
        assert np.allclose(quads[stamp], obs.corners_px, atol=1e-4)


def test_plots_exist_and_the_summary_points_to_them(landing: dict) -> None:
    out: Path = landing["_dir"]
    names = {"trajectory.png", "image_errors.png", "commands.png", "latency.png"}
    assert {Path(p).name for p in landing["plots"]} == names
    assert f"plots: {out / 'trajectory.png'}" in landing["_stdout"]
    for name in names:
        image = cv2.imread(str(out / name))
        assert image is not None and image.shape[0] > 300 and image.shape[1] > 600, name
        assert image.std() > 10, f"{name} is blank"


def test_plot_command_writes_the_same_pngs_and_rejects_a_bad_file(landing: dict,
                                                                  tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "services.cli", "plot",
                           landing["recording"]["path"], "--out", str(tmp_path / "p")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "p").glob("*.png")) == [
        "commands.png", "image_errors.png", "latency.png", "trajectory.png"]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "plot", str(bad)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.startswith("padland plot: ") and proc.stderr.count("\n") == 1


def _replay(router: Router, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "services.cli", "replay", *args],
                          cwd=REPO, env=router.env(), capture_output=True, text=True,
                          timeout=WALL_LIMIT_S)


def test_replay_reruns_detector_and_tracker_with_the_same_observations(
        landing: dict, router: Router, services, recorders, tmp_path: Path) -> None:
    path = Path(landing["recording"]["path"])
    recorded = {}
    for rec in read(path, [_topic(keys.OBSERVATION)]):
        obs = Observation.model_validate(rec.message)
        recorded[obs.header.stamp_ns] = obs
    observations = recorders.record(keys.OBSERVATION, Observation)
    states = recorders.record(keys.TRACK_STATE, TrackState)
    # On the replay's clock (it ticks sim/clock with the recorded stamps): a wall-clock
    # service would refuse recorded stamps as a time jump.
    # In line, as when recorded (lockstep): a background search would answer its frame empty.
    services("detector", PADLAND_CLOCK="sim", PADLAND_DETECTOR_BACKGROUND_ACQUISITION="false")
    services("tracker", PADLAND_CLOCK="sim")
    # 1.5 s of the approach (about 30 frames), each sent once the detector answered the last.
    proc = _replay(router, str(path), "--pace", "detector", "--start", "8", "--duration", "1.5")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    n = int(proc.stdout.split("replayed ")[1].split()[0])
    assert n >= 25 and f"{n} answered by the detector, 0 not" in proc.stdout
    got = observations.wait_count(n)
    states.wait_count(n)
    # The replay starts mid-track: its first frame is an acquisition, whose ECC pyramid goes
    # further down than a track's (``track_coarsest_pad_px``), so it ends within ECC's
    # tolerance of the recorded track's pose, not on it, and the tracks that follow start from
    # there (measured: at most 0.012 px over the 30 frames).
    for obs in got:
        before = recorded[obs.header.stamp_ns]
        assert obs.valid == before.valid and obs.inliers == before.inliers
        if obs.valid:
            assert np.allclose(obs.corners_px, before.corners_px, atol=0.02), (
                obs.header.seq, np.abs(np.subtract(obs.corners_px, before.corners_px)).max())
    assert sum(o.valid for o in got) >= n - 1
    assert states.messages[-1].status.value == "tracking"

    # The same frames as a folder of images (a real drone's capture): same detections.
    folder = tmp_path / "images"
    folder.mkdir()
    picked = got[:3]
    for i, rec in enumerate(r for r in read(path, [_topic(keys.FRAME)])
                            if r.message.timestamp.ToNanoseconds() in
                            {o.header.stamp_ns for o in picked}):
        image = np.frombuffer(rec.message.data, np.uint8).reshape(480, 640, 3)
        assert cv2.imwrite(str(folder / f"{i:03d}.png"), image)
    start = len(observations.messages)
    # The folder's frames start a new timeline at 0 s: the services' sim clock takes it only
    # after its resync interval without ticks (a clock that jumps back is refused before).
    time.sleep(RESYNC_S + 0.5)
    # The frames' lens, as a real camera's calibration is given (= : it starts with a minus).
    proc = _replay(router, str(folder), "--pace", "detector",
                   "--distortion=" + ",".join(str(v) for v in DEFAULT_CAMERA.distortion))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    again = observations.wait_count(start + 3)[start:]
    for obs, before in zip(again, picked, strict=True):  # within ECC's tolerance, as above
        assert obs.valid == before.valid
        if obs.valid:
            assert np.allclose(obs.corners_px, before.corners_px, atol=0.02), (
                obs.header.seq, np.abs(np.subtract(obs.corners_px, before.corners_px)).max())


def test_short_soak_samples_every_service_on_a_looped_recording(landing: dict,
                                                                tmp_path: Path) -> None:
    """``padland soak`` for 0.25 min: the recorded landing loops through the real pipeline.

    At 60 FPS (3x the recorded rate) the 27 s landing takes 9 s, so the 15 s cross a loop.
    """
    proc = subprocess.run([sys.executable, "-m", "services.cli", "soak",
                           landing["recording"]["path"], "--minutes", "0.25", "--fps", "60",
                           "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr  # 1: RSS grew (short warm-up)
    report = json.loads((tmp_path / "soak.json").read_text())
    services = report["services"]
    assert set(services) == {"router", "detector", "tracker", "controller", "replay"}
    n = len(report["t_s"])
    assert n >= 10  # about one sample a second for 15 s
    for name, s in services.items():
        # A Python process with its imports (the replay may still be starting at sample 0).
        assert len(s["rss_mb"]) == n and min(s["rss_mb"][n // 2:]) > 10, name
    # Frames flowed: the detector took some (newest-only: it may drop at 30 FPS), the tracker
    # got every observation it published.
    det, trk = services["detector"], services["tracker"]
    assert det["received"] > 10 and det["cpu_pct_mean"] > 5
    # The tracker received every observation the detector published (a status or two may
    # straddle the last sample), one per frame the detector took.
    assert det["published"] > 10
    assert trk["received"] >= det["published"] - 2
    # Every replayed input is accepted, across the loops too (one clock tick per instant: a
    # frame and the telemetry of its instant share a stamp).
    assert {name: s["rejected"] for name, s in services.items()} == dict.fromkeys(services, 0)
    image = cv2.imread(str(tmp_path / "soak.png"))
    assert image is not None and image.std() > 10
