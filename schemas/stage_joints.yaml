# data/ingest/<recording>/joints.parquet: the recording's joint_states samples (the ingest stage's hand-off to sync).
name: stage_joints
version: 1
columns:
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "JointState header stamp"}
  - {name: log_time_ns, type: int64, nullable: false, unit: ns, doc: "when the recorder got the message"}
  - {name: joint_1, type: float64, nullable: false, unit: rad, doc: "reported position of joint_1"}
  - {name: joint_2, type: float64, nullable: false, unit: rad, doc: "reported position of joint_2"}
  - {name: joint_3, type: float64, nullable: false, unit: rad, doc: "reported position of joint_3"}
  - {name: joint_4, type: float64, nullable: false, unit: rad, doc: "reported position of joint_4"}
  - {name: joint_5, type: float64, nullable: false, unit: rad, doc: "reported position of joint_5"}
  - {name: joint_6, type: float64, nullable: false, unit: rad, doc: "reported position of joint_6"}
