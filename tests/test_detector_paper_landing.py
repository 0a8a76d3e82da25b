"""The low-texture, paper-style pad and a photo land with the default detector backend (issue 5).

With full-frame SIFT the detector lost the paper pad at ~3 m and the vehicle hovered until the
sim-time limit. Measured with ``auto`` (seed 1): position error 2-5 mm, heading 0.03 deg; the
photo (grace_hopper) 0.7 mm, 0.38 deg.
"""

from __future__ import annotations

import pytest

from services.assets import DEFAULT_PAD_PATH, PHOTO_PAD_PATH
from tests.test_end_to_end import _up

PAPER_PAD = DEFAULT_PAD_PATH.with_name("pad_paper.png")
POSITION_TOL_M = 0.05  # the target for every pad kind
HEADING_TOL_DEG = 5.0


@pytest.mark.parametrize("pad", [PAPER_PAD, PHOTO_PAD_PATH], ids=["paper", "photo"])
def test_pad_lands_with_the_default_backend(tmp_path, pad) -> None:
    data = _up(tmp_path, "--pad", str(pad))
    assert data["landed"] is True, data["_stdout"]
    assert data["pad"] == str(pad)  # the summary names the pad it flew
    assert data["position_error_m"] < POSITION_TOL_M, data
    assert data["heading_error_deg"] < HEADING_TOL_DEG, data
