"""The persistent compilation cache of the command line: a second run of a command loads every
program from the cache (no new entry) and gives the same results bit for bit; ``--no-cache``
and ``PTSMC_JAX_CACHE_DIR=off`` leave no cache behind."""

import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from ptsmc_jax._execute import cache_directory

SWEEP = ["sweep", "--approximator", "exact", "--n", "4", "--t1", "0.05", "--no-figures"]


def test_the_folder_is_keyed_by_the_versions(tmp_path, monkeypatch):
    monkeypatch.setenv("PTSMC_JAX_CACHE_DIR", str(tmp_path))
    folder = cache_directory()
    assert folder is not None and folder.parent == tmp_path
    for package in ("jax", "jaxlib", "ptsmc_jax"):
        assert f"{package}-{metadata.version(package)}" in folder.name
    monkeypatch.setenv("PTSMC_JAX_CACHE_DIR", "off")
    assert cache_directory() is None
    monkeypatch.delenv("PTSMC_JAX_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_directory() == tmp_path / "xdg" / "ptsmc_jax" / folder.name


def _ptsmc(args: list[str], cache: str) -> None:
    env = os.environ | {"PTSMC_JAX_CACHE_DIR": cache}
    code = "import sys; from ptsmc_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    subprocess.run([sys.executable, "-c", code, *args], env=env, check=True, capture_output=True)


def _entries(folder: Path) -> set[str]:
    return {path.name for path in folder.rglob("*") if path.is_file() and "lock" not in path.name}


@pytest.mark.slow  # fresh Python processes
def test_a_warm_run_compiles_nothing_and_gives_the_same_rows(tmp_path):
    cache = tmp_path / "cache"
    _ptsmc([*SWEEP, "--out", str(tmp_path / "cold")], str(cache))
    (folder,) = cache.iterdir()
    cold = _entries(folder)
    assert cold, "the cold run wrote no cache entry"
    _ptsmc([*SWEEP, "--out", str(tmp_path / "warm")], str(cache))
    assert _entries(folder) == cold  # every program came from the cache
    rows = [(tmp_path / run / "results.csv").read_text() for run in ("cold", "warm")]
    assert rows[0] == rows[1]


@pytest.mark.slow  # fresh Python processes
def test_no_cache_and_off_leave_no_cache(tmp_path):
    _ptsmc([*SWEEP, "--no-cache", "--out", str(tmp_path / "a")], str(tmp_path / "cache"))
    _ptsmc([*SWEEP, "--out", str(tmp_path / "b")], "off")
    assert not (tmp_path / "cache").exists()
    assert (tmp_path / "a" / "results.csv").read_text() == (
        tmp_path / "b" / "results.csv"
    ).read_text()
