"""The code follows the project's lint rules (ruff: pyflakes, pycodestyle, docstrings, naming)."""

import subprocess
import sys

from tests.conftest import REPO


def test_ruff_clean() -> None:
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
