# samples.parquet: one row per color frame of every recording, whatever became of it.
# The single source of truth for code (pipeline/io/tables.py builds the Arrow schema from it and
# validates every write) and for docs (README's column table is generated from it and tested).
name: samples
version: 1
columns:
  - {name: recording, type: string, nullable: false, unit: "", doc: "recording file or directory stem"}
  - {name: frame_index, type: int32, nullable: false, unit: "", doc: "color frame number in the recording, by header stamp"}
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "color image header stamp"}
  - {name: log_time_ns, type: int64, nullable: false, unit: ns, doc: "when the recorder got the color image"}
  - {name: status, type: string, nullable: false, unit: "", doc: "led_not_found | depth_invalid | no_joint_state | x_out_of_range | rmse_above_gate | accepted"}
  - {name: joint_1, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (NaN: no_joint_state)"}
  - {name: joint_2, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns"}
  - {name: joint_3, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns"}
  - {name: joint_4, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns"}
  - {name: joint_5, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns"}
  - {name: joint_6, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns"}
  - {name: end_effector_x, type: float64, nullable: true, unit: m, doc: "FK LED position, world"}
  - {name: end_effector_y, type: float64, nullable: true, unit: m, doc: "FK LED position, world"}
  - {name: end_effector_z, type: float64, nullable: true, unit: m, doc: "FK LED position, world"}
  - {name: end_effector_roll, type: float64, nullable: true, unit: rad, doc: "FK orientation, R = Rz(yaw) Ry(pitch) Rx(roll)"}
  - {name: end_effector_pitch, type: float64, nullable: true, unit: rad, doc: "FK orientation"}
  - {name: end_effector_yaw, type: float64, nullable: true, unit: rad, doc: "FK orientation"}
  - {name: led_u, type: float64, nullable: true, unit: px, doc: "LED sub-pixel column (NaN: led_not_found)"}
  - {name: led_v, type: float64, nullable: true, unit: px, doc: "LED sub-pixel row"}
  - {name: led_confidence, type: float64, nullable: true, unit: "", doc: "detector confidence in [0, 1]"}
  - {name: depth_m, type: float64, nullable: true, unit: m, doc: "robust depth at the LED along the optical axis"}
  - {name: depth_valid_fraction, type: float64, nullable: true, unit: "", doc: "share of valid depth pixels in the LED window"}
  - {name: depth_stamp_ns, type: int64, nullable: true, unit: ns, doc: "header stamp of the paired depth frame (null: none)"}
  - {name: depth_3D_x, type: float64, nullable: true, unit: m, doc: "camera-derived LED position, world"}
  - {name: depth_3D_y, type: float64, nullable: true, unit: m, doc: "camera-derived LED position, world"}
  - {name: depth_3D_z, type: float64, nullable: true, unit: m, doc: "camera-derived LED position, world"}
  - {name: rmse, type: float64, nullable: true, unit: m, doc: "sqrt(((FK - camera)^2 summed over x, y, z) / 3)"}
  - {name: joint_gap_s, type: float64, nullable: true, unit: s, doc: "larger distance from stamp_ns to the joint samples either side"}
  - {name: online_distance_m, type: float64, nullable: true, unit: m, doc: "distance to the online node's /camera/deprojection_position at this stamp"}
  - {name: led_occluded, type: bool, nullable: false, unit: "", doc: "the LED is found but partly covered (point-asymmetric blob): led_u/led_v biased away from the cover"}
  - {name: led_jump, type: bool, nullable: false, unit: "", doc: "the LED position is far off the line between its neighbours in time (marked, not rejected)"}
  - {name: trajectory_id, type: int64, nullable: true, unit: "", doc: "trajectory (dwell or move) within the recording"}
  - {name: split, type: string, nullable: true, unit: "", doc: "train | val | test for accepted rows, null otherwise"}
