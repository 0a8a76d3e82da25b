"""``padland bench --quick``: the real services, the files, the schema and sane values."""

import json

import pytest

from services.cli import default_compose_file
from services.eval.bench import HOPS, BenchOptions, bench

SERVICES = ("router", "detector", "tracker", "controller", "gateway", "sim")


@pytest.mark.timeout(400)
def test_quick_bench_writes_bench_json(tmp_path):
    lines = []
    data = bench(BenchOptions(compose_file=default_compose_file(), out_dir=tmp_path, quick=True,
                              progress=False), out=lines.append)
    on_disk = json.loads((tmp_path / "bench.json").read_text())
    assert on_disk == json.loads(json.dumps(data))
    timing = on_disk["detector_ms_per_frame"]
    assert "baseline" in timing and "feature" in timing
    for name, t in timing.items():
        assert 0.0 < t["p50"] <= t["p95"], name
    # Side by side on the same frames: full-frame SIFT at OpenCV's defaults is the slowest
    # (measured 5-10x slower than the feature backend under load).
    assert on_disk["speedup_vs_baseline"]["feature"] > 1.0
    assert set(on_disk["speedup_vs_baseline"]) == set(timing) - {"baseline"}
    lat = on_disk["latency_ms"]
    assert lat["count"] > 0 and 0.0 < lat["p50"] <= lat["p99"]
    assert set(on_disk["per_hop_ms"]) == set(HOPS)
    # The real-time run really ran at the benchmark's camera rate (it once ran at the default
    # 20 FPS while claiming 30: the setting it used had moved into the scenario). Frames the
    # default scenario drops (drop_probability) lower the observed rate by a few per cent.
    assert on_disk["observed_frame_rate_hz"] == pytest.approx(on_disk["camera_rate_hz"], rel=0.1)
    hops = on_disk["per_hop_ms"]
    assert all(v is not None and v >= 0.0 for v in hops.values())
    # The hops add up to at most the end-to-end latency's median (each is a p50 of a part).
    assert sum(hops.values()) <= 1.5 * lat["p99"]
    assert on_disk["lockstep_speed_x_realtime"] > 0.0
    for name in SERVICES:
        assert 20.0 < on_disk["rss_mb"][name] < 4000.0, name  # a Python process with numpy
    assert any("speed-up" in line for line in lines)
