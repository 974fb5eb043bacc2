# data/ingest/<recording>/deprojected.parquet: the online node's /camera/deprojection_position points.
name: stage_deprojected
version: 1
columns:
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "PointStamped header stamp"}
  - {name: log_time_ns, type: int64, nullable: false, unit: ns, doc: "when the recorder got the message"}
  - {name: frame_id, type: string, nullable: false, unit: "", doc: "the point's frame (empty: world)"}
  - {name: x, type: float64, nullable: true, unit: m, doc: "point x in frame_id"}
  - {name: y, type: float64, nullable: true, unit: m, doc: "point y in frame_id"}
  - {name: z, type: float64, nullable: true, unit: m, doc: "point z in frame_id"}
