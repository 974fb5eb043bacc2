"""The whole command on other MCAP layouts: the same frames rewritten by mcap's own Writer, timed as a user runs it.

Run:  .venv/bin/python bench/bench_layouts.py              # 10 s of the 30 s bench recording, 2 passes
      .venv/bin/python bench/bench_layouts.py --seconds 20 --repeats 3

Files written by other recorders differ from the simulator's (zstd, ~4.6 MB chunks, fully indexed): ROS 2's
recorder makes smaller chunks, some writers use lz4 or no compression, a recorder killed before its summary
leaves no chunk index, a few writers do not chunk at all. This rewrites the first ``--seconds`` of
bench_pipeline's cached 30 s recording (every message, the same bytes and log times) with
``mcap.writer.Writer`` in each layout below, then times, interleaved and as child processes
(``bench_command.run_child``): ``armpipe -v run FILE --params params.yaml --out DIR --skip-train`` and mcap's
``make_reader(f).iter_messages()`` of the same file. Printed per layout: wall, CPU and frames/s of both, their
ratio, the command's ingest -> gate CPU-ms per frame. Results: bench/results/layouts.json. The layouts:
  zstd-4MB      zstd, 4 MB chunks, indexed (close to the simulator's own files)
  zstd-768kB    zstd, 768 kB chunks (ROS 2's recorder default chunk size)
  zstd-64kB     zstd, 64 kB chunks (many small chunks)
  lz4-1MB       lz4, 1 MB chunks
  none-1MB      uncompressed chunks (reading is nearly free: the ratio shows the pipeline's own cost)
  zstd-killed   zstd, 1 MB chunks, cut where its Data End record would start (what a recorder killed after
                its last chunk leaves: no summary, each chunk's Message Index records after it); mcap's
                reader cannot iterate such a file, so its column is the same file before the cut
  zstd-noindex  zstd, 1 MB chunks, no chunk or message index (a writer told to write none: read
                sequentially, every chunk decompressed once to count the topics and again to read them)
  unchunked     no chunks at all (messages as top-level records)
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

import bench_command as bc  # noqa: E402  (bench/ is not a package)
import bench_pipeline as bp  # noqa: E402

RESULTS = BENCH / "results" / "layouts.json"


def layouts() -> dict[str, dict[str, Any]]:
    from mcap.writer import CompressionType, IndexType

    zstd, lz4, none = CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE
    return {
        "zstd-4MB": {"chunk_size": 4 << 20, "compression": zstd},
        "zstd-768kB": {"chunk_size": 768 << 10, "compression": zstd},
        "zstd-64kB": {"chunk_size": 64 << 10, "compression": zstd},
        "lz4-1MB": {"chunk_size": 1 << 20, "compression": lz4},
        "none-1MB": {"chunk_size": 1 << 20, "compression": none},
        "zstd-killed": {"chunk_size": 1 << 20, "compression": zstd, "killed": True},
        "zstd-noindex": {
            "chunk_size": 1 << 20,
            "compression": zstd,
            "index_types": IndexType.NONE,
            "use_summary_offsets": False,
        },
        "unchunked": {"use_chunking": False},
    }


MAGIC = b"\x89MCAP0\r\n"
FOOTER_RECORD_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, summary crc
DATA_END_RECORD_BYTES = 1 + 8 + 4  # opcode, length, data section crc


def cut_before_data_end(path: Path) -> None:
    """``path`` cut where its Data End record starts: no Data End, summary or footer, as a killed recorder
    leaves it (the Footer's summary start, or the Footer itself when there is no summary, follows Data End)."""
    data = path.read_bytes()
    footer = len(data) - len(MAGIC) - FOOTER_RECORD_BYTES
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    data_end = (summary_start or footer) - DATA_END_RECORD_BYTES
    assert data[data_end] == 0x0F, "no Data End record where the footer says"
    with path.open("r+b") as handle:
        handle.truncate(data_end)


def rewrite(src: Path, seconds: float, folder: Path) -> tuple[dict[str, Path], int]:
    """Every layout's file of the first ``seconds`` of ``src``, and the color frames in it (a killed
    layout's intact twin beside it as ``NAME-intact.mcap``)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as stream:
        reader = make_reader(stream)
        first = None
        kept = []
        for schema, channel, message in reader.iter_messages():
            first = message.log_time if first is None else first
            if message.log_time - first <= seconds * 1e9:
                kept.append((schema, channel, message))
    frames = sum(channel.topic == bp.COLOR for _, channel, _ in kept)
    paths = {}
    for name, options in layouts().items():
        options = dict(options)
        killed = options.pop("killed", False)
        path = folder / f"{name}.mcap"
        with path.open("wb") as out:
            writer = Writer(out, **options)
            writer.start()
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for schema, channel, message in kept:
                if schema.id not in schema_ids:
                    schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channel_ids:
                    channel_ids[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schema_ids[schema.id], channel.metadata
                    )
                writer.add_message(
                    channel_ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence
                )
            writer.finish()
        if killed:
            shutil.copyfile(path, intact(path))
            cut_before_data_end(path)
        paths[name] = path
    return paths, frames


def intact(path: Path) -> Path:
    return path.with_name(f"{path.stem}-intact{path.suffix}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="of the 30 s bench recording (default 10)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--workdir", type=Path, default=None, help="bench_pipeline's recording cache")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    started = time.perf_counter()
    workdir = args.workdir or Path(tempfile.gettempdir()) / "armpipe-bench"
    source = bp.ensure_recordings([bc.cases(False)["short"]], workdir)["short"]
    machine_before = bp.machine(bp.parallel_gain())
    with tempfile.TemporaryDirectory(prefix="armpipe-layouts-") as tmp:
        paths, frames = rewrite(source, args.seconds, Path(tmp))
        best: dict[str, dict[str, dict[str, Any]]] = {name: {} for name in paths}
        for rep in range(args.repeats):
            for name, path in paths.items():
                for kind in ("armpipe", "mcap-raw"):
                    readable = intact(path) if kind == "mcap-raw" and intact(path).exists() else path
                    r = bc.measure(kind, readable, frames)
                    if kind not in best[name] or r["wall_s"] < best[name][kind]["wall_s"]:
                        best[name][kind] = r
                    print(f"pass {rep + 1}/{args.repeats} {name:13s} {kind:9s} {r['wall_s']:6.2f} s wall "
                          f"{r['cpu_s']:6.2f} s cpu", flush=True)  # fmt: skip
        sizes = {name: path.stat().st_size for name, path in paths.items()}
    print(f"\n{frames} color frames ({args.seconds:g} s) per file; best of {args.repeats} passes")
    header = ("layout", "MB", "armpipe s", "cpu s", "mcap s", "ratio", "ingest ms/frame")
    print("{:13s} {:>5s} {:>9s} {:>6s} {:>7s} {:>6s} {:>16s}".format(*header))
    table = {}
    for name, kinds in best.items():
        a, m = kinds["armpipe"], kinds["mcap-raw"]
        ratio = m["wall_s"] / a["wall_s"]
        ingest_ms = 1e3 * a["stages_s"]["ingest -> sync -> locate -> gate"] / frames
        table[name] = {"size_mb": sizes[name] / 1e6, "armpipe": a, "mcap_raw": m, "ratio": ratio}
        print(f"{name:13s} {sizes[name] / 1e6:5.0f} {a['wall_s']:9.2f} {a['cpu_s']:6.2f} {m['wall_s']:7.2f} "
              f"{ratio:6.2f} {ingest_ms:16.2f}")  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "command": "bench/bench_layouts.py",
        "seconds": args.seconds,
        "frames": frames,
        "repeats": args.repeats,
        "elapsed_s": round(time.perf_counter() - started, 1),
        "machine": {"before": machine_before, "after": bp.machine(bp.parallel_gain())},
        "layouts": table,
    }
    args.out.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
