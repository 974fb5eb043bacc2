"""What a short ``armpipe run`` imports: a recording too short to calibrate never pays for scipy (about 400 modules,
0.15-0.35 s of start-up), threadpoolctl, torch, matplotlib or pandas (docs/development.md#start-up)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NOT_NEEDED = (
    "scipy", "threadpoolctl", "torch", "matplotlib", "onnx", "dask", "distributed", "foxglove", "lerobot", "pandas",
    "dateutil",
)  # fmt: skip

# the command in this process (own_process=False: no os._exit), then the modules it left imported
PROBE = (
    "import json, sys\n"
    "from pipeline.cli import _main\n"
    "try:\n"
    "    _main(sys.argv[1:-1])\n"
    "except SystemExit as done:\n"
    "    code = done.code\n"
    "open(sys.argv[-1], 'w').write(json.dumps({'code': code, 'modules': sorted(sys.modules)}))\n"
)


def test_a_run_that_fits_no_calibration_imports_no_scipy(tmp_path):
    from pipeline.simulate import SimConfig, simulate_session

    rec = tmp_path / "short.mcap"
    simulate_session(rec, SimConfig(duration_s=1.0, seed=5, width=320, height=240))
    out, report = tmp_path / "out", tmp_path / "modules.json"
    args = ["run", str(rec), "--params", "params.yaml", "--skip-train", "--out", str(out), str(report)]
    res = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    seen = json.loads(report.read_text())
    assert seen["code"] == 0, res.stderr
    summary = json.loads((out / "qa" / "summary.json").read_text())
    assert summary["calibration"]["camera"] == "nominal"  # the fit was not run: what this test is about
    assert (out / "qa" / "report.html").is_file()  # the report (jinja2) was written all the same
    imported = {m.split(".")[0] for m in seen["modules"]}
    assert {"cv2", "pyarrow", "jinja2"} <= imported  # the probe saw the run's imports
    assert not imported & set(NOT_NEEDED), sorted(imported & set(NOT_NEEDED))
