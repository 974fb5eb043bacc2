# data/sync/<recording>.parquet: the sync stage's joints at each color frame (row order: frames.parquet's).
name: stage_sync
version: 1
columns:
  - {name: joint_1, type: float64, nullable: true, unit: rad, doc: "joint interpolated at the frame's stamp (null: joints_ok is false)"}
  - {name: joint_2, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_3, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_4, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_5, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_6, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_gap_s, type: float64, nullable: true, unit: s, doc: "larger distance to the joint samples either side (null: none on one side)"}
  - {name: joints_ok, type: bool, nullable: false, unit: "", doc: "joint_gap_s is within sync.max_joint_gap_s"}
