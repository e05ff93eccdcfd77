"""Shared fixtures: the demo data, the CLI binary and its outputs to compare against."""

import os
import pathlib
import subprocess

import pytest

import sphere

REPO = pathlib.Path(__file__).resolve().parents[2]


def sphere_bin() -> pathlib.Path:
    """The `sphere` CLI: $SPHERE_BIN, else the cargo build next to this checkout."""
    env = os.environ.get("SPHERE_BIN")
    candidates = [pathlib.Path(env)] if env else [
        REPO / "target" / "debug" / "sphere",
        REPO / "target" / "release" / "sphere",
    ]
    for c in candidates:
        if c.is_file():
            return c
    raise RuntimeError(
        f"no sphere binary at {[str(c) for c in candidates]}: run `cargo build` "
        "(or set SPHERE_BIN) before the Python tests"
    )


def run_cli(*args: str) -> str:
    out = subprocess.run([str(sphere_bin()), *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"sphere {' '.join(args)} failed:\n{out.stderr}")
    return out.stdout


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("demo")
    sphere.write_demo(root)
    return root


@pytest.fixture(scope="session")
def engine() -> "sphere.Engine":
    """The embedded model on the default backend (llvmpipe in CI)."""
    return sphere.Engine()


@pytest.fixture(scope="session")
def cli_demo(tmp_path_factory) -> pathlib.Path:
    """`sphere demo`: the embedded model on every demo frame, stereo depth."""
    out = tmp_path_factory.mktemp("cli-demo")
    run_cli("demo", "--out", str(out))
    return out
