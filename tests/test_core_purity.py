"""The algorithm cores must not import zenoh (STYLE rule 2)."""

import subprocess
import sys

CORES = (
    "services.detector.geometry",
    "services.detector.features",
    "services.detector.detector",
    "services.tracker.kalman",
    "services.tracker.track",
)


def test_cores_do_not_import_zenoh():
    code = (
        "import importlib, sys\n"
        f"for name in {CORES!r}:\n"
        "    importlib.import_module(name)\n"
        "bad = sorted(m for m in sys.modules if m == 'zenoh' or m.startswith('zenoh.')\n"
        "             or m.startswith('pydantic_settings'))\n"
        "print(','.join(bad))\n"
        "assert all(n in sys.modules for n in " + repr(CORES) + ")\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "", f"cores imported: {out.stdout.strip()}"
