# samples.parquet: one row per color frame of every recording, whatever became of it.
# The single source of truth for code (pipeline/io/tables.py builds the Arrow schema from it and
# validates every write) and for docs (docs/outputs.md's column table is generated from it and tested).
# Each column's unit and doc are written into the Parquet file's field metadata ("unit", "description"),
# so the file describes itself. Units: numeric columns name one (SI; "1" for a dimensionless number or an
# index); strings and flags have none (""). nullable: a missing value is a Parquet null, never NaN.
name: samples
version: 2
columns:
  - {name: recording, type: string, nullable: false, unit: "", doc: "recording file or directory stem"}
  - {name: frame_index, type: int32, nullable: false, unit: "1", doc: "color frame number in the recording, by header stamp"}
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "color image header stamp (nanoseconds since the Unix epoch)"}
  - {name: log_time_ns, type: int64, nullable: false, unit: ns, doc: "when the recorder got the color image (nanoseconds since the Unix epoch)"}
  - {name: status, type: string, nullable: false, unit: "", doc: "led_not_found | depth_invalid | no_joint_state | x_out_of_range | rmse_above_gate | accepted (first failing check wins)"}
  - {name: status_detail, type: string, nullable: true, unit: "", doc: "which kind of the status (see status_details below): set on every rejected row armpipe writes, null on accepted ones"}
  - {name: joint_1, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (null: no_joint_state)"}
  - {name: joint_2, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (null: no_joint_state)"}
  - {name: joint_3, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (null: no_joint_state)"}
  - {name: joint_4, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (null: no_joint_state)"}
  - {name: joint_5, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (null: no_joint_state)"}
  - {name: joint_6, type: float64, nullable: true, unit: rad, doc: "joint interpolated at stamp_ns (null: no_joint_state)"}
  - {name: end_effector_x, type: float64, nullable: true, unit: m, doc: "FK LED position, world (null: no joints)"}
  - {name: end_effector_y, type: float64, nullable: true, unit: m, doc: "FK LED position, world (null: no joints)"}
  - {name: end_effector_z, type: float64, nullable: true, unit: m, doc: "FK LED position, world (null: no joints)"}
  - {name: end_effector_roll, type: float64, nullable: true, unit: rad, doc: "FK orientation, R = Rz(yaw) Ry(pitch) Rx(roll) (null: no joints)"}
  - {name: end_effector_pitch, type: float64, nullable: true, unit: rad, doc: "FK orientation (null: no joints)"}
  - {name: end_effector_yaw, type: float64, nullable: true, unit: rad, doc: "FK orientation (null: no joints)"}
  - {name: led_u, type: float64, nullable: true, unit: px, doc: "LED sub-pixel column, pixel centres at integers (null: led_not_found)"}
  - {name: led_v, type: float64, nullable: true, unit: px, doc: "LED sub-pixel row (null: led_not_found)"}
  - {name: led_confidence, type: float64, nullable: true, unit: "1", doc: "detector confidence in [0, 1]"}
  - {name: depth_m, type: float64, nullable: true, unit: m, doc: "robust depth at the LED along the optical axis (null: depth_invalid or no LED)"}
  - {name: depth_valid_fraction, type: float64, nullable: true, unit: "1", doc: "share of the LED window's pixels on the LED's surface, in [0, 1] (null: no window read)"}
  - {name: depth_stamp_ns, type: int64, nullable: true, unit: ns, doc: "header stamp of the paired depth frame (null: none)"}
  - {name: depth_3D_x, type: float64, nullable: true, unit: m, doc: "camera-derived LED position, world (null: no depth or no camera model)"}
  - {name: depth_3D_y, type: float64, nullable: true, unit: m, doc: "camera-derived LED position, world"}
  - {name: depth_3D_z, type: float64, nullable: true, unit: m, doc: "camera-derived LED position, world"}
  - {name: rmse, type: float64, nullable: true, unit: m, doc: "sqrt(((FK - camera)^2 summed over x, y, z) / 3), metres (the report shows it in mm, labelled)"}
  - {name: joint_gap_s, type: float64, nullable: true, unit: s, doc: "larger distance from stamp_ns to the joint samples either side (null: none on one side)"}
  - {name: online_distance_m, type: float64, nullable: true, unit: m, doc: "distance to the online node's /camera/deprojection_position at this stamp (null: none within 20 ms)"}
  - {name: led_occluded, type: bool, nullable: false, unit: "", doc: "the LED is found but partly covered (point-asymmetric blob): led_u/led_v biased away from the cover"}
  - {name: led_jump, type: bool, nullable: false, unit: "", doc: "the LED position is far off the line between its neighbours in time (marked, not rejected)"}
  - {name: trajectory_id, type: int64, nullable: true, unit: "1", doc: "trajectory (dwell or move) within the recording"}
  - {name: split, type: string, nullable: true, unit: "", doc: "train | val | test for accepted rows, null otherwise"}
# status_detail's values: the kinds of each status (an accepted row has none). pipeline/gate/checks.py
# assigns them; writes are checked against this table.
status_details:
  led_not_found:
    not_detected: "the detector found no LED in the frame"
    second_light: "a light was found but the other-arm check dropped it: two lights where this arm's LED is expected (ambiguous), or a light but none there (docs/method.md, the other arm's LED)"
    static_false_led: "the detection was a static false LED (stays put while the arm moves) and no usable runner-up"
  depth_invalid:
    no_depth_frame: "no depth frame paired with this color frame (depth_stamp_ns is null)"
    no_depth_window: "a depth frame is paired but no depth window around the LED was kept"
    too_few_valid_pixels: "fewer valid pixels on the LED's surface than depth.min_valid_fraction (depth_valid_fraction says how many)"
  no_joint_state:
    outside_joint_samples: "no joint_states sample before or after the frame's stamp (joint_gap_s is null)"
    joint_gap: "the joint samples either side are farther than sync.max_joint_gap_s (joint_gap_s says how far)"
  x_out_of_range:
    x_above_range: "camera-derived world x above gate.x_range"
  rmse_above_gate:
    above_allow_rmse: "rmse above gate.allow_rmse"
    no_camera_position: "no camera-derived position to compare (rmse is null: no camera model)"
    off_neighbours: "within the gate, but the residual (camera - FK) is off its neighbours' median by more than the recording's neighbour threshold (gate.model calibrated; a wrong detection the gate's width let through)"
