# data/locate/<recording>.parquet: the locate stage's LED depth and position per color frame (frames.parquet's order).
# cand_a_* / cand_b_*: both of a frame's lights, for the gate's check against the calibrated references
# (pipeline.vision.expected.calibrated_choice), filled only where a second light moves on its own path.
name: stage_locate
version: 1
columns:
  - {name: led_found, type: bool, nullable: false, unit: "", doc: "the LED is found after the checks across frames"}
  - {name: led_u, type: float64, nullable: true, unit: px, doc: "LED sub-pixel column (null: not found)"}
  - {name: led_v, type: float64, nullable: true, unit: px, doc: "LED sub-pixel row (null: not found)"}
  - {name: led_confidence, type: float64, nullable: true, unit: "1", doc: "detector confidence in [0, 1]"}
  - {name: depth_m, type: float64, nullable: true, unit: m, doc: "robust depth at the LED along the optical axis"}
  - {name: depth_valid_fraction, type: float64, nullable: true, unit: "1", doc: "share of the LED window's pixels on the LED's surface (null: no window read)"}
  - {name: depth_ok, type: bool, nullable: false, unit: "", doc: "LED found, depth frame paired and depth_m valid"}
  - {name: led_occluded, type: bool, nullable: false, unit: "", doc: "the LED is partly covered"}
  - {name: led_jump, type: bool, nullable: false, unit: "", doc: "the LED position is far off the line between its neighbours in time"}
  - {name: led_second_light, type: bool, nullable: false, unit: "", doc: "a light was found but dropped by the other-arm check: two lights where this arm's LED is expected, or none there (vision.expected)"}
  - {name: led_optical_x, type: float64, nullable: true, unit: m, doc: "LED position in the camera's optical frame"}
  - {name: led_optical_y, type: float64, nullable: true, unit: m, doc: "as led_optical_x"}
  - {name: led_optical_z, type: float64, nullable: true, unit: m, doc: "as led_optical_x"}
  - {name: depth_3D_x, type: float64, nullable: true, unit: m, doc: "LED position, world"}
  - {name: depth_3D_y, type: float64, nullable: true, unit: m, doc: "as depth_3D_x"}
  - {name: depth_3D_z, type: float64, nullable: true, unit: m, doc: "as depth_3D_x"}
  - {name: cand_a_u, type: float64, nullable: true, unit: px, doc: "two lights on their own paths (the expected check ran; else null): the detector's choice (ingest's led_u/v), column"}
  - {name: cand_a_v, type: float64, nullable: true, unit: px, doc: "as cand_a_u, row"}
  - {name: cand_a_depth_m, type: float64, nullable: true, unit: m, doc: "robust depth read in cand_a's own depth window"}
  - {name: cand_a_valid_fraction, type: float64, nullable: true, unit: "1", doc: "as depth_valid_fraction, cand_a's window"}
  - {name: cand_a_optical_x, type: float64, nullable: true, unit: m, doc: "cand_a deprojected, optical frame"}
  - {name: cand_a_optical_y, type: float64, nullable: true, unit: m, doc: "as cand_a_optical_x"}
  - {name: cand_a_optical_z, type: float64, nullable: true, unit: m, doc: "as cand_a_optical_x"}
  - {name: cand_a_occluded, type: bool, nullable: false, unit: "", doc: "cand_a is partly covered"}
  - {name: cand_b_u, type: float64, nullable: true, unit: px, doc: "two lights on their own paths (the expected check ran; else null): its runner-up (ingest's led_alt_u/v), column"}
  - {name: cand_b_v, type: float64, nullable: true, unit: px, doc: "as cand_b_u, row"}
  - {name: cand_b_depth_m, type: float64, nullable: true, unit: m, doc: "robust depth read in cand_b's own depth window"}
  - {name: cand_b_valid_fraction, type: float64, nullable: true, unit: "1", doc: "as depth_valid_fraction, cand_b's window"}
  - {name: cand_b_optical_x, type: float64, nullable: true, unit: m, doc: "cand_b deprojected, optical frame"}
  - {name: cand_b_optical_y, type: float64, nullable: true, unit: m, doc: "as cand_b_optical_x"}
  - {name: cand_b_optical_z, type: float64, nullable: true, unit: m, doc: "as cand_b_optical_x"}
  - {name: cand_b_occluded, type: bool, nullable: false, unit: "", doc: "cand_b is partly covered"}
