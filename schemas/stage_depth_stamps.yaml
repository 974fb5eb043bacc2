# data/ingest/<recording>/depth_stamps.parquet: header stamps of every depth frame of the recording.
name: stage_depth_stamps
version: 1
columns:
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "depth image header stamp"}
