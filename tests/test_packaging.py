"""A built wheel works outside the repository: data files from the package, the same samples as the checkout.

The wheel is built from a copy of the working tree (``pip wheel --no-build-isolation``, offline, with the
project venv's setuptools) and installed with ``pip install --no-deps --target``; it runs on the project venv's
interpreter with PYTHONPATH set to that target, so the installed package, not the editable checkout, is what gets
imported (checked through ``pipeline.__file__``), while the dependencies come from the venv.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "recordings" / "lab_session_demo.mcap"
SOURCE = ["pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "docs"]
SOURCE += ["params.yaml", "pipeline", "schemas", "robots"]


def _build_and_install(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    for name in SOURCE:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "_resources"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copyfile(REPO / name, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q"]
    env = dict(os.environ, PIP_NO_INDEX="1")  # offline: nothing may be fetched
    dist = tmp_path / "dist"
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", dist, src], check=True, env=env,
                   capture_output=True, timeout=300)  # fmt: skip
    wheels = list(dist.glob("armpipe-*.whl"))
    assert len(wheels) == 1
    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", site, wheels[0]], check=True, env=env,
                   capture_output=True, timeout=300)  # fmt: skip
    return site


def _wheel_env(site: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "ARMPIPE_LOG")}
    env["PYTHONPATH"] = str(site)
    env["PYTHONSAFEPATH"] = "1"  # no script directory or cwd on sys.path
    return env


@pytest.mark.slow
def test_a_wheel_installed_outside_the_repo_runs_the_sample_like_the_checkout(tmp_path):
    site = _build_and_install(tmp_path)
    env = _wheel_env(site)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    probe = subprocess.run(
        [sys.executable, "-c", "import pipeline, pipeline.resources as r; print(pipeline.__file__); "
         "print(r.resource_root()); print(r.bundled_robot_path('hex7bot_left'))"],
        cwd=outside, env=env, capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    module, root, robot = probe.stdout.splitlines()
    assert Path(module).is_relative_to(site), "the editable checkout was imported, not the wheel"
    assert Path(root) == site / "pipeline" / "_resources" and Path(robot).is_relative_to(site)
    armpipe = site / "bin" / "armpipe"
    # no params file, no robots/ and no schemas/ here: defaults and bundled files from the package
    wheel_run = subprocess.run(
        [str(armpipe), "-q", "run", str(SAMPLE), "--out", "out", "--skip-train"],
        cwd=outside, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert wheel_run.returncode == 0, wheel_run.stderr
    inspected = subprocess.run(
        [str(armpipe), "inspect", str(SAMPLE)], cwd=outside, env=env, capture_output=True, text=True, timeout=300
    )
    assert inspected.returncode == 0, inspected.stderr
    assert "joint names are not checked" not in inspected.stdout  # the bundled robot was found

    checkout_run = subprocess.run(
        [str(Path(sys.executable).parent / "armpipe"), "-q", "run", str(SAMPLE), "--params", "params.yaml",
         "--out", str(tmp_path / "ref"), "--skip-train"],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert checkout_run.returncode == 0, checkout_run.stderr
    wheel = pd.read_parquet(outside / "out" / "samples.parquet")
    checkout = pd.read_parquet(tmp_path / "ref" / "samples.parquet")
    assert len(wheel) == 450 and (wheel["status"] == "accepted").sum() > 0
    pd.testing.assert_frame_equal(wheel, checkout, check_exact=True)


# --- pinned dependencies --------------------------------------------------------------------------------------


def test_constraints_pin_exactly_the_installed_dependency_closure():
    """constraints.txt is what scripts/lock.sh writes from this venv: a dependency added to pyproject.toml, or
    upgraded in the venv, without `bash scripts/lock.sh` fails here."""
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import lock
    finally:
        sys.path.pop(0)
    pins = {}
    for line in (REPO / "constraints.txt").read_text(encoding="utf-8").splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            pins[name] = version
    from packaging.version import Version

    expected = {name: Version(v).public for name, v in lock.closure().items()}
    assert pins == expected, "constraints.txt is stale: run bash scripts/lock.sh"
    assert pins["torch"] == "2.13.0" and "armpipe" not in pins
    assert {"typer", "numpy", "pyarrow", "pytest"} <= set(pins)
