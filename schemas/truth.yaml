# <stem>.truth.parquet: the simulator's ground truth, one row per colour frame (pipeline/simulate).
# What a correct pipeline should find for each frame of a simulated recording.
name: truth
version: 1
columns:
  - {name: recording, type: string, nullable: false, unit: "", doc: "recording file or directory stem"}
  - {name: frame_index, type: int32, nullable: false, unit: "", doc: "colour frame number, by header stamp"}
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "colour (and depth, camera_info) header stamp"}
  - {name: log_time_ns, type: int64, nullable: false, unit: ns, doc: "log time of the colour message"}
  - {name: joint_1, type: float64, nullable: true, unit: rad, doc: "reported joint_states linearly interpolated at stamp_ns (NaN: no sample on one side)"}
  - {name: joint_2, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_3, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_4, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_5, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: joint_6, type: float64, nullable: true, unit: rad, doc: "as joint_1"}
  - {name: true_joint_1, type: float64, nullable: false, unit: rad, doc: "physical joint at stamp_ns (servo wiggle, lag, ringing, gravity sag included)"}
  - {name: true_joint_2, type: float64, nullable: false, unit: rad, doc: "as true_joint_1"}
  - {name: true_joint_3, type: float64, nullable: false, unit: rad, doc: "as true_joint_1"}
  - {name: true_joint_4, type: float64, nullable: false, unit: rad, doc: "as true_joint_1"}
  - {name: true_joint_5, type: float64, nullable: false, unit: rad, doc: "as true_joint_1"}
  - {name: true_joint_6, type: float64, nullable: false, unit: rad, doc: "as true_joint_1"}
  - {name: end_effector_x, type: float64, nullable: true, unit: m, doc: "nominal FK (robot file) of joint_1..6, world"}
  - {name: end_effector_y, type: float64, nullable: true, unit: m, doc: "nominal FK"}
  - {name: end_effector_z, type: float64, nullable: true, unit: m, doc: "nominal FK"}
  - {name: end_effector_roll, type: float64, nullable: true, unit: rad, doc: "nominal FK orientation"}
  - {name: end_effector_pitch, type: float64, nullable: true, unit: rad, doc: "nominal FK orientation"}
  - {name: end_effector_yaw, type: float64, nullable: true, unit: rad, doc: "nominal FK orientation"}
  - {name: led_world_x, type: float64, nullable: false, unit: m, doc: "true LED position (physical arm), world"}
  - {name: led_world_y, type: float64, nullable: false, unit: m, doc: "true LED position, world"}
  - {name: led_world_z, type: float64, nullable: false, unit: m, doc: "true LED position, world"}
  - {name: led_u, type: float64, nullable: false, unit: px, doc: "true LED pixel column (pixel centres are integers), also where hidden"}
  - {name: led_v, type: float64, nullable: false, unit: px, doc: "true LED pixel row"}
  - {name: led_depth_m, type: float64, nullable: false, unit: m, doc: "true LED depth along the optical axis"}
  - {name: led_radius_px, type: float64, nullable: false, unit: px, doc: "rendered LED core radius"}
  - {name: led_visible, type: bool, nullable: false, unit: "", doc: "the LED is drawn in the colour frame"}
  - {name: depth_present, type: bool, nullable: false, unit: "", doc: "a depth message with this stamp exists"}
  - {name: depth_hole, type: bool, nullable: false, unit: "", doc: "the depth frame is zero at and around the LED"}
  - {name: joint_gap_s, type: float64, nullable: false, unit: s, doc: "larger distance from stamp_ns to the joint samples either side (inf: none)"}
  - {name: rmse, type: float64, nullable: true, unit: m, doc: "sqrt(|nominal FK - true LED|^2 / 3)"}
  - {name: expected_status, type: string, nullable: false, unit: "", doc: "status per CONTRACT precedence with the params' gate and sync figures"}
  - {name: near_gate, type: bool, nullable: false, unit: "", doc: "rmse within 2 mm of gate.allow_rmse or x within 5 mm of gate.x_range: a status a measurement may flip"}
  - {name: segment_id, type: int64, nullable: false, unit: "", doc: "motion segment (dwell or move) index"}
  - {name: segment_kind, type: string, nullable: false, unit: "", doc: "dwell | move"}
  - {name: event, type: string, nullable: true, unit: "", doc: "led_hidden | depth_hole | depth_dropped | joint_gap | led_out_of_view | null"}
  - {name: online_x, type: float64, nullable: true, unit: m, doc: "the online node's /camera/deprojection_position for this stamp (NaN: none published)"}
  - {name: online_y, type: float64, nullable: true, unit: m, doc: "as online_x"}
  - {name: online_z, type: float64, nullable: true, unit: m, doc: "as online_x"}
