# data/ingest/<recording>/frames.parquet: the ingest stage's per color frame hand-off to sync and locate (DVC).
# Units and docs go into the file's field metadata (see samples.yaml). Sentinels where noted (-1, 0, empty bytes).
name: stage_frames
version: 1
columns:
  - {name: frame_index, type: int32, nullable: false, unit: "1", doc: "color frame number in the recording, by header stamp"}
  - {name: stamp_ns, type: int64, nullable: false, unit: ns, doc: "color image header stamp"}
  - {name: log_time_ns, type: int64, nullable: false, unit: ns, doc: "when the recorder got the color image"}
  - {name: led_found, type: bool, nullable: false, unit: "", doc: "the detector found the LED in this frame (before the checks across frames)"}
  - {name: decoded, type: bool, nullable: false, unit: "", doc: "the color image decoded"}
  - {name: led_u, type: float64, nullable: true, unit: px, doc: "LED sub-pixel column (null: not found)"}
  - {name: led_v, type: float64, nullable: true, unit: px, doc: "LED sub-pixel row (null: not found)"}
  - {name: led_confidence, type: float64, nullable: true, unit: "1", doc: "detector confidence in [0, 1]"}
  - {name: led_peak, type: float64, nullable: true, unit: "1", doc: "brightest core value of the candidate, 8-bit pixel value 0..255"}
  - {name: led_halo_ratio, type: float64, nullable: true, unit: "1", doc: "mean R / max(mean G, mean B) of the ring around the candidate"}
  - {name: led_asymmetry, type: float64, nullable: true, unit: "1", doc: "point asymmetry of the blob about (u, v), 0 symmetric to 1"}
  - {name: led_alt_u, type: float64, nullable: true, unit: px, doc: "runner-up candidate's column (null: none)"}
  - {name: led_alt_v, type: float64, nullable: true, unit: px, doc: "runner-up candidate's row (null: none)"}
  - {name: led_core_area_px, type: int64, nullable: false, unit: px, doc: "pixels in the candidate's core (a count; 0: none)"}
  - {name: led_hint_u, type: float64, nullable: true, unit: px, doc: "where the nominal FK through the recording's camera pose puts the LED, column (null: no joint samples within 100 ms on both sides, or off the image)"}
  - {name: led_hint_v, type: float64, nullable: true, unit: px, doc: "the FK hint's row"}
  - {name: led_hint_depth_m, type: float64, nullable: true, unit: m, doc: "the FK point's depth along the optical axis"}
  - {name: led_occluded, type: bool, nullable: false, unit: "", doc: "the LED is found but partly covered"}
  - {name: led_alt_occluded, type: bool, nullable: false, unit: "", doc: "the runner-up is partly covered"}
  - {name: has_depth, type: bool, nullable: false, unit: "", doc: "a depth frame is paired with this color frame"}
  - {name: depth_stamp_ns, type: int64, nullable: false, unit: ns, doc: "header stamp of the paired depth frame (0: has_depth is false)"}
  - {name: window_u0, type: int64, nullable: false, unit: px, doc: "column of the depth window's top-left pixel (-1: no window)"}
  - {name: window_v0, type: int64, nullable: false, unit: px, doc: "row of the depth window's top-left pixel (-1: no window)"}
  - {name: depth_window, type: binary, nullable: false, unit: "", doc: "raw depth around the LED (pipeline.ingest.evidence.window_array reads it; empty: none)"}
  - {name: alt_depth_window, type: binary, nullable: false, unit: "", doc: "raw depth around the runner-up (empty: none)"}
  - {name: alt_window_u0, type: int64, nullable: false, unit: px, doc: "column of the runner-up's window (-1: none)"}
  - {name: alt_window_v0, type: int64, nullable: false, unit: px, doc: "row of the runner-up's window (-1: none)"}
  - {name: crop, type: binary, nullable: false, unit: "", doc: "32x32 RGB crop at the LED for the QA report, JPEG as the thumbnail (empty: none kept)"}
  - {name: thumbnail, type: binary, nullable: false, unit: "", doc: "JPEG thumbnail of the frame for the QA report (empty: none kept)"}
