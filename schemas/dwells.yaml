# dwells.parquet: one averaged sample per stationary dwell (the lab's manual practice: hold still, average,
# keep one good sample). A dwell is a trajectory of the split's segmentation where the fastest joint is slower
# than split.dwell_velocity_rad_s (pipeline/split/trajectories.py); its accepted frames, less those farther
# than dwells.outlier_sigmas robust sigmas from the dwell's median camera position, are averaged
# (pipeline/split/dwells.py). Written beside samples.parquet by `armpipe run` and by the DVC split stage;
# units, docs and nulls as in samples.yaml.
name: dwells
version: 1
columns:
  - {name: recording, type: string, nullable: false, unit: "", doc: "recording file or directory stem"}
  - {name: trajectory_id, type: int64, nullable: false, unit: "1", doc: "the dwell's trajectory (samples.parquet's trajectory_id)"}
  - {name: split, type: string, nullable: true, unit: "", doc: "the trajectory's split (train | val | test; null: none of its frames accepted)"}
  - {name: status, type: string, nullable: false, unit: "", doc: "ok | too_few_frames | spread_above_gate (see statuses below)"}
  - {name: start_stamp_ns, type: int64, nullable: false, unit: ns, doc: "header stamp of the dwell's first color frame"}
  - {name: end_stamp_ns, type: int64, nullable: false, unit: ns, doc: "header stamp of the dwell's last color frame"}
  - {name: frames, type: int32, nullable: false, unit: "1", doc: "color frames in the dwell, whatever their status"}
  - {name: frames_accepted, type: int32, nullable: false, unit: "1", doc: "of them, frames the gate accepted"}
  - {name: frames_used, type: int32, nullable: false, unit: "1", doc: "of those, frames averaged (within dwells.outlier_sigmas robust sigmas of the dwell's median position)"}
  - {name: joint_1, type: float64, nullable: true, unit: rad, doc: "mean of the used frames' joint (null: no frame used)"}
  - {name: joint_2, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_3, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_4, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_5, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_6, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_1_std, type: float64, nullable: true, unit: rad, doc: "sample standard deviation of the used frames' joint_1 (null: fewer than 2 frames)"}
  - {name: joint_2_std, type: float64, nullable: true, unit: rad, doc: "as joint_1_std, of joint_2"}
  - {name: joint_3_std, type: float64, nullable: true, unit: rad, doc: "as joint_1_std, of joint_3"}
  - {name: joint_4_std, type: float64, nullable: true, unit: rad, doc: "as joint_1_std, of joint_4"}
  - {name: joint_5_std, type: float64, nullable: true, unit: rad, doc: "as joint_1_std, of joint_5"}
  - {name: joint_6_std, type: float64, nullable: true, unit: rad, doc: "as joint_1_std, of joint_6"}
  - {name: end_effector_x, type: float64, nullable: true, unit: m, doc: "mean FK LED position of the used frames, world (samples' end_effector_*)"}
  - {name: end_effector_y, type: float64, nullable: true, unit: m, doc: "as end_effector_x"}
  - {name: end_effector_z, type: float64, nullable: true, unit: m, doc: "as end_effector_x"}
  - {name: end_effector_roll, type: float64, nullable: true, unit: rad, doc: "circular mean of the used frames' FK orientation"}
  - {name: end_effector_pitch, type: float64, nullable: true, unit: rad, doc: "as end_effector_roll"}
  - {name: end_effector_yaw, type: float64, nullable: true, unit: rad, doc: "as end_effector_roll"}
  - {name: depth_3D_x, type: float64, nullable: true, unit: m, doc: "mean camera-derived LED position of the used frames, world: the averaged measurement"}
  - {name: depth_3D_y, type: float64, nullable: true, unit: m, doc: "as depth_3D_x"}
  - {name: depth_3D_z, type: float64, nullable: true, unit: m, doc: "as depth_3D_x"}
  - {name: depth_3D_x_std, type: float64, nullable: true, unit: m, doc: "sample standard deviation of the used frames' depth_3D_x (null: fewer than 2 frames)"}
  - {name: depth_3D_y_std, type: float64, nullable: true, unit: m, doc: "as depth_3D_x_std, of depth_3D_y"}
  - {name: depth_3D_z_std, type: float64, nullable: true, unit: m, doc: "as depth_3D_x_std, of depth_3D_z"}
  - {name: spread_m, type: float64, nullable: true, unit: m, doc: "sqrt((depth_3D_x_std^2 + depth_3D_y_std^2 + depth_3D_z_std^2) / 3): one frame's scatter about the dwell's mean (the gate's RMSE form)"}
  - {name: rmse, type: float64, nullable: true, unit: m, doc: "sqrt(((mean FK - mean camera)^2 summed over x, y, z) / 3) of the averaged sample"}
# status's values, in this order of precedence (the first that holds wins).
statuses:
  too_few_frames: "fewer than dwells.min_frames frames used (averaged values are still given when at least one is)"
  spread_above_gate: "spread_m above dwells.max_spread_m: the LED or the arm was not still enough to average"
  ok: "an averaged sample to keep: at least dwells.min_frames frames used, spread_m within dwells.max_spread_m"
