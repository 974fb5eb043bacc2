"""`dvc repro` against `armpipe run` on the bundled sample with the project's params.yaml (the defaults).

    python bench/sample_dvc_vs_run.py [OUT_DIR]

A fresh copy of the repository (pipeline/, schemas/, robots/, params.yaml, dvc.yaml, pyproject.toml and the
sample in recordings/) becomes a git + DVC repository; ``armpipe dvc-stages`` writes archive.yaml and
``dvc repro split`` runs ingest@, sync@, locate@, calibrate, gate and split. ``armpipe run recordings/
--skip-train`` runs in the same copy. Prints which of samples.parquet, splits/*.parquet and the calibration
files (and dwells.parquet) are byte-identical, and the stages DVC ran; exits 1 when a sample or split file differs.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ["pipeline", "schemas", "robots", "params.yaml", "dvc.yaml", "pyproject.toml"]
COMPARED = ["samples.parquet", "splits/train.parquet", "splits/val.parquet", "splits/test.parquet", "dwells.parquet"]
ALSO = ["calibration/calibration.json", "calibration/robot.yaml"]


def _sh(args: list[str], cwd: Path) -> str:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    env["PYTHONPATH"] = str(cwd)  # the copy's own pipeline/
    res = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    return res.stdout


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="sample_dvc_vs_run_"))
    copy = out / "repo"
    if copy.exists():
        shutil.rmtree(copy)
    (copy / "recordings").mkdir(parents=True)
    shutil.copy2(ROOT / "recordings" / "lab_session_demo.mcap", copy / "recordings")
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, copy / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, copy / name)
    git = ["git", "-c", "user.email=bench@example", "-c", "user.name=bench"]
    _sh(["armpipe", "dvc-stages"], copy)
    _sh(["git", "init", "-q"], copy)
    _sh([*git, "add", "-A"], copy)
    _sh([*git, "commit", "-qm", "copy"], copy)
    _sh(["dvc", "init", "-q"], copy)
    _sh(["dvc", "config", "core.analytics", "false"], copy)
    log = _sh(["dvc", "repro", "split"], copy)
    ran = [line.split("'")[1] for line in log.splitlines() if line.startswith("Running stage '")]
    print("dvc repro split ran: " + ", ".join(ran))
    run = ["armpipe", "run", "recordings", "--params", "params.yaml", "--out", "run", "--skip-train", "--no-progress"]
    _sh(run, copy)
    differ = []
    for name in COMPARED + ALSO:
        same = (copy / "data" / name).read_bytes() == (copy / "run" / name).read_bytes()
        print(f"  {'identical' if same else 'DIFFERENT'}: {name}")
        if not same and name in COMPARED:
            differ.append(name)
    sys.exit(1 if differ else 0)


if __name__ == "__main__":
    main()
