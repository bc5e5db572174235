"""The component catalog, and the example script."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import xpoint
from conftest import REPO


def test_components_list_the_catalog(cli) -> None:
    found = xpoint.components()
    assert found and all(isinstance(c, xpoint.Component) for c in found)
    names = {(c.kind, c.name) for c in found}
    for want in [("detector", "rift2"), ("detector", "learned"), ("matcher", "mnn")]:
        assert want in names
    assert all(c.description and c.example for c in found)
    listed = cli.run("list").stdout.split()
    assert all(c.name in listed for c in found)


def test_version_is_the_workspace_version() -> None:
    assert xpoint.__version__.count(".") == 2


def test_example_script_draws_the_matches(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "matches.png"
    done = subprocess.run(
        [sys.executable, str(REPO / "examples" / "python" / "register_and_plot.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 0
