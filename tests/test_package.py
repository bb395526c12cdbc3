"""What a user of the package sees before running a filter: its version and a clean lint (of the package and its examples)."""

import importlib
import importlib.metadata
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import jaxslam

ROOT = Path(__file__).resolve().parents[1]


def test_version_is_the_installed_metadata():
    assert jaxslam.__version__ == importlib.metadata.version("jaxslam")


def test_version_without_metadata_says_unknown(monkeypatch):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    try:
        assert importlib.reload(jaxslam).__version__ == "0+unknown"
    finally:
        monkeypatch.undo()
        importlib.reload(jaxslam)
    assert jaxslam.__version__ == importlib.metadata.version("jaxslam")


@pytest.mark.skipif(importlib.util.find_spec("ruff") is None, reason="ruff is not installed (pip install -e '.[test]' brings it)")
def test_package_passes_ruff():
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "jaxslam", "examples"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
