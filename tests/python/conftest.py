"""Shared fixtures: where the build and the shared data are."""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def build_dir() -> pathlib.Path:
    path = pathlib.Path(os.environ.get("PARASIGHT_BUILD_DIR", ROOT / "build"))
    if not (path / "CMakeCache.txt").exists():
        pytest.fail(f"no configured build in {path}; run scripts/dev configure build first")
    return path


@pytest.fixture(scope="session")
def parasight(build_dir) -> pathlib.Path:
    exe = build_dir / "clients" / "parasight" / "parasight"
    if not exe.exists():
        pytest.fail(f"{exe} is missing; run scripts/dev build first")
    return exe


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    path = ROOT.parent / "shared" / "data"
    if not path.is_dir():
        pytest.skip(f"shared data folder {path} is absent")
    return path


@pytest.fixture(scope="session")
def parasightd(build_dir) -> pathlib.Path:
    exe = build_dir / "daemon" / "parasightd"
    if not exe.exists():
        pytest.fail(f"{exe} is missing; run scripts/dev build first")
    return exe
