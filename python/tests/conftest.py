"""Shared fixtures: the shipped sample pairs and the workspace's `xpoint` binary, run the way a
user runs it, so that the Python results can be held to the CLI's outputs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional

import pytest

sys.path.insert(0, str(Path(__file__).parent))

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "data"
CONFIGS = REPO / "configs"
WEIGHTS = REPO / "weights"

INFRARED = DATA / "infrared-optical" / "infrared.jpg"
OPTICAL = DATA / "infrared-optical" / "optical.jpg"
THERMAL = DATA / "thermal-optical" / "thermal.png"
VISIBLE = DATA / "thermal-optical" / "visible.png"
VISIBLE_WARPED = DATA / "thermal-optical" / "visible_warped.png"


def _find_cli() -> Optional[Path]:
    """XPOINT_BIN, else the newest release or debug build in CARGO_TARGET_DIR or the
    workspace (the newest is the likeliest to be built from the same sources)."""
    given = os.environ.get("XPOINT_BIN")
    if given:
        return Path(given)
    roots = [Path(os.environ["CARGO_TARGET_DIR"])] if "CARGO_TARGET_DIR" in os.environ else []
    roots.append(REPO / "target")
    found = [r / p / "xpoint" for r in roots for p in ("release", "debug")]
    found = [exe for exe in found if exe.is_file()]
    return max(found, key=lambda exe: exe.stat().st_mtime, default=None)


class Cli:
    """The `xpoint` binary."""

    def __init__(self, exe: Path) -> None:
        self.exe = exe

    def run(self, *args: Any, cwd: Optional[Path] = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(self.exe), *map(str, args)],
            capture_output=True,
            text=True,
            cwd=cwd,
            timeout=600,
        )

    def register(self, a: Path, b: Path, out: Path, *extra: Any) -> Dict[str, Any]:
        """homography.json of `xpoint register A B --out OUT EXTRA...`."""
        done = self.run("register", a, b, "--out", out, *extra)
        assert done.returncode in (0, 2), done.stderr
        return json.loads((out / "homography.json").read_text())

    def detect(self, image: Path, out: Path, *extra: Any) -> Dict[str, Any]:
        """features.json of `xpoint detect IMAGE --out OUT EXTRA...`."""
        done = self.run("detect", image, "--out", out, *extra)
        assert done.returncode == 0, done.stderr
        return json.loads(out.read_text())

    def error(self, *args: Any) -> str:
        """The message of a failing command, without the `error: ` prefix."""
        done = self.run(*args)
        assert done.returncode == 1, (done.returncode, done.stderr)
        lines: List[str] = [l for l in done.stderr.splitlines() if l.startswith("error: ")]
        assert lines, done.stderr
        return lines[-1][len("error: ") :]


@pytest.fixture(scope="session")
def cli() -> Cli:
    exe = _find_cli()
    if exe is None:
        # As the Rust golden tests: missing reference data fails unless the run opts out.
        message = "no xpoint binary: build it with `cargo build -p xpoint-cli` or set XPOINT_BIN"
        if os.environ.get("XPOINT_SKIP_GOLDEN") == "1":
            pytest.skip(message)
        pytest.fail(message + " (or set XPOINT_SKIP_GOLDEN=1 to skip the parity tests)")
    assert exe.is_file(), f"XPOINT_BIN={exe} does not exist"
    return Cli(exe)
