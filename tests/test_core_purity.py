"""Algorithm cores have no I/O: no Zenoh, no settings, no bus runtime (STYLE rule 2)."""

import subprocess
import sys

import pytest

from tests.conftest import REPO

NO_IO = ("zenoh", "pydantic_settings", "services.runtime")
CORES = {
    "services.detector.geometry": NO_IO,
    "services.detector.features": NO_IO,
    "services.detector.detector": NO_IO,
    "services.tracker.kalman": NO_IO,
    "services.tracker.track": NO_IO,
    "services.controller.pid": NO_IO,
    "services.controller.landing": NO_IO,
    "services.controller.presets": NO_IO,
    "services.controller.tilt": NO_IO,
    # The gateway's cores build MAVLink fields as numbers; only the shell touches pymavlink.
    "services.gateway.px4_protocol": (*NO_IO, "pymavlink"),
    "services.gateway.mission": (*NO_IO, "pymavlink"),
    "services.gateway.stream": (*NO_IO, "pymavlink"),
    "services.gateway.autopilot": (*NO_IO, "pymavlink"),
    "services.gateway.statustext": (*NO_IO, "pymavlink"),
    "services.gateway.landing_target": (*NO_IO, "pymavlink"),
    "services.gateway.companion_lost": (*NO_IO, "pymavlink"),
    # The PX4 stand-in builds pymavlink message objects but owns no socket.
    "services.sim.camera_model": NO_IO,
    "services.sim.dynamics": NO_IO,
    "services.sim.px4": NO_IO,
    "services.sim.world": NO_IO,
    "services.sim.scenario": NO_IO,
    "services.sim.wind": NO_IO,
    "services.sim.sensors": NO_IO,
    "services.sim.camera_effects": NO_IO,
    "services.sim.px4_params": NO_IO,
    "services.sim.px4_mission": NO_IO,
    "services.sim.px4_streams": NO_IO,
    "services.sim.px4_precland": NO_IO,
    "services.sim.px4_sih_pose": NO_IO,
    "services.launcher.compose": NO_IO,
    "services.launcher.summary": NO_IO,
    # How a bus message looks in Foxglove: the same for the recording and the live view.
    "services.recorder.foxglove_msgs": NO_IO,
    "services.recorder.channels": NO_IO,
}


@pytest.mark.parametrize("module", sorted(CORES))
def test_core_imports_no_io(module: str) -> None:
    forbidden = CORES[module]
    code = (f"import importlib, sys; importlib.import_module({module!r}); "
            f"print(','.join(sorted(m for m in sys.modules "
            f"if any(m == f or m.startswith(f + '.') for f in {forbidden!r}))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, check=True, timeout=60)
    assert out.stdout.strip() == "", f"{module} imports {out.stdout.strip()}"
