"""Every bad input is one line on stderr, the documented exit status, within seconds.

Each case runs the real command as a user would; the expected reason is what the user got
wrong (the value they gave), the status is the README's: 2 for bad input. No traceback ever.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.assets import DEFAULT_PAD_PATH, MAX_PAD_SIDE_PX, load_pad
from tests.conftest import REPO, free_port

_LOG_INFO = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ \w+ INFO ")
FAST_S = 60  # [s] generous for a loaded 2-core machine; each case takes a few seconds


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PADLAND_")}
    env.update(PYTHONUNBUFFERED="1", **extra)
    return env


def _run(args: list[str], timeout_s: float = FAST_S, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=REPO,
                          env=_clean_env(**env), capture_output=True, text=True,
                          timeout=timeout_s)


def _assert_clear_error(proc: subprocess.CompletedProcess, code: int, *words: str) -> None:
    err = proc.stderr.strip()
    assert proc.returncode == code, (proc.returncode, proc.stdout[-2000:], err)
    assert "Traceback" not in proc.stderr + proc.stdout, err
    # A service logs its settings at start (INFO lines); beyond those, one line says why.
    lines = [line for line in err.splitlines() if line.strip() and not _LOG_INFO.match(line)]
    assert len(lines) == 1, err
    for word in words:
        assert word in lines[0], (word, lines[0])


@pytest.fixture(scope="module")
def bad_pads(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("pads")
    pads = {"white": d / "white.png", "tiny": d / "tiny.png", "corrupt": d / "corrupt.png",
            "text": d / "notes.png"}
    cv2.imwrite(str(pads["white"]), np.full((300, 300, 3), 255, np.uint8))
    cv2.imwrite(str(pads["tiny"]), np.random.default_rng(0).integers(0, 255, (8, 8, 3),
                                                                     dtype=np.uint8))
    pads["corrupt"].write_bytes(DEFAULT_PAD_PATH.read_bytes()[:400])  # truncated PNG
    pads["text"].write_text("not an image\n")
    return pads


@pytest.mark.parametrize("args,words", [
    (["--seed", "-1"], ["--seed", "-1"]),
    (["--seed", str(2**40)], ["--seed", str(2**40)]),
    (["--seed", "one"], ["--seed", "one"]),
    (["--timeout", "0"], ["--timeout"]),
    (["--pad-radius", "-1"], ["--pad-radius"]),
])
def test_bad_options(args: list[str], words: list[str]) -> None:
    _assert_clear_error(_run(["up", *args]), 2, *words)


@pytest.mark.parametrize("kind,words", [
    ("white", ["blank"]), ("tiny", ["8x8"]), ("corrupt", ["could not be decoded"]),
    ("text", ["could not be decoded"]), ("missing", ["not found"]),
])
def test_bad_pad_images(bad_pads: dict[str, Path], tmp_path: Path, kind: str,
                        words: list[str]) -> None:
    path = bad_pads.get(kind, tmp_path / "missing.png")
    _assert_clear_error(_run(["up", "--pad", str(path)]), 2, str(path), *words)


def test_huge_pad_is_downscaled(tmp_path: Path) -> None:
    """8000x8000: read once and downscaled, so the detector's template stays small."""
    big = cv2.resize(load_pad(), (8000, 8000), interpolation=cv2.INTER_NEAREST)
    path = tmp_path / "big.png"
    cv2.imwrite(str(path), big)
    pad = load_pad(path)
    assert pad.shape == (MAX_PAD_SIDE_PX, MAX_PAD_SIDE_PX, 3)
    # Same picture: the downscaled pad matches the original at that size.
    expected = cv2.resize(big, (MAX_PAD_SIDE_PX,) * 2, interpolation=cv2.INTER_AREA)
    assert np.array_equal(pad, expected)


@pytest.mark.parametrize("env,words", [
    ({"PADLAND_CONTROLLER_PRESET": "foo"}, ["controller", "preset", "'foo'"]),
    ({"PADLAND_DETECTOR_METHOD": "magic"}, ["detector", "method", "'magic'"]),
    ({"PADLAND_CONFIG": "/nonexistent/padland.yaml"}, ["/nonexistent/padland.yaml"]),
    ({"PADLAND_ZENOH_CONNECT": "garbage"}, ["PADLAND_ZENOH_CONNECT", "garbage"]),
    ({"PADLAND_ZENOH_CONFIG_FILE": "/nonexistent/zenoh.json5"}, ["/nonexistent/zenoh.json5"]),
])
def test_bad_settings_for_up(env: dict[str, str], words: list[str]) -> None:
    _assert_clear_error(_run(["up"], **env), 2, *words)


@pytest.mark.parametrize("env,words", [
    ({"PADLAND_ZENOH_CONNECT": "tcp/127.0.0.1"}, ["tcp/127.0.0.1", "port"]),
    ({"PADLAND_ZENOH_CONNECT": "garbage/1"}, ["garbage"]),
    ({"PADLAND_ZENOH_MODE": "turbo"}, ["zenoh_mode", "turbo"]),
    ({"PADLAND_CONTROLLER_PRESET": "foo"}, ["preset", "foo"]),
])
def test_bad_settings_for_a_service(env: dict[str, str], words: list[str]) -> None:
    _assert_clear_error(_run(["run", "controller"], **env), 2, *words)


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_unreachable_endpoint_fails_instead_of_saying_ready(mode: str) -> None:
    """Nothing listens on port 1: the service gives up after connect_timeout_s, exit 2."""
    proc = _run(["run", "tracker"], PADLAND_ZENOH_MODE=mode,
                PADLAND_ZENOH_CONNECT="tcp/127.0.0.1:1", PADLAND_CONNECT_TIMEOUT_S="1")
    assert "ready" not in proc.stderr.split("cannot open")[0].split("INFO")[-1]
    _assert_clear_error(proc, 2, "tcp/127.0.0.1:1", mode)


def test_router_on_a_busy_port() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        proc = _run(["run", "router"], PADLAND_ROUTER_LISTEN=endpoint)
    _assert_clear_error(proc, 2, endpoint)


def test_gateway_on_a_busy_mavlink_port(router) -> None:
    port = free_port(socket.SOCK_DGRAM)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", port))
        proc = _run(["run", "gateway"], PADLAND_ZENOH_CONNECT=router.endpoint,
                    PADLAND_GATEWAY_MAVLINK_CONNECTION=f"udpin:127.0.0.1:{port}")
    _assert_clear_error(proc, 2, f"udpin:127.0.0.1:{port}")


def test_camera_with_an_unreadable_video_file(router, tmp_path: Path) -> None:
    video = tmp_path / "broken.avi"
    video.write_bytes(b"RIFF\x00\x00\x00\x00AVI LIST" + bytes(2000))
    proc = _run(["run", "camera"], PADLAND_ZENOH_CONNECT=router.endpoint,
                PADLAND_CAMERA_SOURCE=str(video))
    assert proc.returncode != 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert str(video) in proc.stderr
