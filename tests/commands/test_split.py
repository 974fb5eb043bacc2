"""``armpipe split`` (the DVC stage) on a --samples file it cannot use: one line naming the file, exit 2."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from pipeline import cli

PARAMS = Path(__file__).resolve().parents[2] / "params.yaml"


def split_cli(capsys: pytest.CaptureFixture[str], samples: Path, out: Path) -> tuple[int, str]:
    with pytest.raises(SystemExit) as done:
        cli.main(["-q", "split", "--samples", str(samples), "--params", str(PARAMS), "--out", str(out)])
    return int(done.value.code or 0), capsys.readouterr().err


def _not_parquet(path: Path) -> Path:
    path.write_bytes(b"PAR1 this is not a parquet file")
    return path


def _wrong_table(path: Path) -> Path:
    pd.DataFrame({"stamp_ns": [1, 2], "u": [0.5, 1.5]}).to_parquet(path)
    return path


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda p: p, "not found; run the stage that writes it"),
        (_not_parquet, "cannot read stage output ("),
        (_wrong_table, "samples lack columns ['recording', 'joint_1'"),
    ],
    ids=["missing", "not-parquet", "other-table"],
)
def test_a_samples_file_it_cannot_use_is_one_line_naming_it_and_exit_2(capsys, tmp_path, make, reason) -> None:
    samples = make(tmp_path / "gated.parquet")
    code, err = split_cli(capsys, samples, tmp_path / "out")
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"armpipe: error: {samples}: "), err
    assert reason in lines[0] and "internal error" not in err
    assert not (tmp_path / "out").exists()
