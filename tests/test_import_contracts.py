"""The layering rule (docs/architecture.md): onboard, firmware_sim and fleet_manager import none of
each other, only hil wires them, onboard never imports pybullet. import-linter checks the contracts
declared in pyproject.toml."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept() -> None:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert exe is not None, "import-linter is not installed (it is a dev dependency)"
    result = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "4 kept, 0 broken" in result.stdout


def test_onboard_source_names_no_physics_engine() -> None:
    # A second, plain look: not even a lazy import inside a function may reach the plant.
    for path in (ROOT / "onboard").rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert "pybullet" not in text and "firmware_sim" not in text, path
