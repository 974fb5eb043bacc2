# armpipe parameters: the default for `armpipe run` and what dvc.yaml reads.
# Keys named in ../shared/CONTRACT.md keep their meaning; the rest are armpipe's own.
robot: robots/hex7bot_left.yaml   # relative to this file
recordings: recordings            # what the DVC pipeline processes (a recording or a folder of them)
topics:
  joint_states: /left_arm/joint_states
  color: /camera/color/image_raw
  depth: /camera/aligned_depth_to_color/image_raw
  camera_info: /camera/color/camera_info
  deprojected: /camera/deprojection_position
  tf_static: /tf_static
camera:
  world_to_camera_link: {xyz: [0.0, 0.018, 0.435], rpy: [0.0, 0.0, 0.0]}   # only when the recording has no /tf_static
  world_frame: world
  optical_frame: camera_color_optical_frame
  source: calibrated            # calibrated (fitted from the batch, else /tf_static) | tf_static (else params, with a problem line) | params
sync:
  max_joint_gap_s: 0.1          # a frame farther than this from joint samples on either side gets no_joint_state
  depth_tolerance_s: 0.005      # depth partner: same header stamp, else nearest within this
  pairing_window_s: 1.0         # how long (log time) a frame waits for its partner; bounds memory
  method: local_quadratic       # joints at the image stamp: local_quadratic (5 samples a side, linear at gaps and kinks) | linear
  camera_time_offset_s: calibrated   # header stamp = sense time + offset (joints at stamp - offset): seconds | calibrated (per recording, else 0)
detect:
  core_min_value: 200           # V (0-255) a saturated LED core must reach
  core_max_saturation: 110      # the core is near-white: low HSV saturation
  halo_min_red_ratio: 1.35      # mean R / max(G, B) in the ring around the core
  min_confidence: 0.5           # below this the frame is led_not_found
  window_px: 7                  # half-size of the centroid window around the peak
  core_min_contrast: 150.0      # the core's lowest channel above the local background's (rejects reflections)
  occlusion_max_asymmetry: 0.13 # point asymmetry of the blob above which the frame is led_occluded
  static_min_travel_px: 8.0     # a site seen while a second detection travels this far is a static false LED
  jump_px: 6.0                  # off the line between its neighbours in time by more: led_jump
  track_window_px: 40           # LED tracking: half-size of the window searched around the last LED (0: off)
  full_search_every: 10         # a full-frame search at least every this many frames while tracking
depth:
  window_px: 3                  # half-size of the depth window around the LED pixel
  min_valid_fraction: 0.3       # fewer valid depth pixels than this -> depth_invalid
  min_m: 0.1
  max_m: 3.0
gate:
  allow_rmse: auto              # metres; RMSE = sqrt((dx^2 + dy^2 + dz^2) / 3) | auto (calibrated arm: from the fit's residuals, docs/calibration.md; nominal arm: 0.025)
  x_range: 1.0                  # metres; camera-derived world x above this is out of range
  model: calibrated             # calibrated (calibration/robot.yaml, else the nominal file) | nominal (FK of the nominal robot file)
  bound_by_residuals: true      # calibrated arm: a number for allow_rmse is a ceiling, the gate the tighter of it and auto | false: the number as given
  neighbour_check: true         # gate.model calibrated: a residual off its neighbours' by more than max(5 sigma, 1.5 mm) is rmse_above_gate | false: off
split:
  fractions: {train: 0.8, val: 0.1, test: 0.1}
  seed: 42
  dwell_velocity_rad_s: 0.05    # joint speed below which the arm dwells
  min_trajectory_frames: 3      # shorter dwell/move runs join the run before them
  gap_s: 0.5                    # frames with joints farther apart than this start a new trajectory
  velocity_window_frames: 2     # joint speed by a centred difference over +-this many frames
  stratify: true                # order each recording's trajectories by workspace region before sampling
  stratify_voxel_m: 0.1         # region size for stratification
  balance_on: accepted          # accepted: fractions of accepted frames; all: of all frames (re-gating moves nothing)
dwells:                         # one averaged sample per dwell trajectory: dwells.parquet (pipeline/split/dwells.py)
  min_frames: 5                 # fewer frames averaged than this: too_few_frames
  max_spread_m: 0.002           # spread_m (RMS of the per-axis std of the camera position) above this: spread_above_gate
  outlier_sigmas: 3.0           # frames farther than this many robust sigmas from the dwell's median are not averaged
  train: false                  # train on each ok dwell's averaged sample in place of its frames
  calibrate_weights: false      # calibration weighs each dwell's frames by 1 / its measured spread
train:
  label_source: fk              # fk: analytic FK pose labels; camera: camera-measured positions (FK orientation)
  architecture: default         # default (wrap-free, sin/cos) | seed (the seed's 6-128-64-6 and recipe)
  fk_residual: true             # fk.onnx = analytic FK of the label robot + a learned residual (default architecture)
  hidden: [64, 64]              # FK hidden widths (default architecture; the residual's)
  ik_hidden: [128, 128]
  activation: silu              # relu | silu | gelu | tanh
  epochs: 100                   # FK, at most (early stopping on val)
  ik_epochs: 40                 # IK, at most
  batch_size: 256
  learning_rate: 0.003          # AdamW, one-cycle schedule peak
  weight_decay: 0.0001
  patience: 5                   # epochs without a better val loss before stopping
  seed: 42
  synth_samples: 5000           # random-joint FK samples mixed into training (0: recorded data only)
  synth_joint_noise_rad: 0.0    # Gaussian noise on those samples' joints
  feature_floor: 0.1            # scale floor of angle-like input features (no blow-up on constant joints)
  position_floor_m: 0.01        # scale floor of position features/targets
  ik_rotation_weight: 0.3       # weight of orientation against position (per 0.1 m) in the IK objective
  ik_limit_weight: 10.0         # penalty on IK outputs beyond the joint limits
  threads: 1                    # torch CPU threads (results are deterministic for a fixed count)
  seed_recipe: {epochs: 50, batch_size: 32, learning_rate: 0.001}   # the seed's Keras fit, for architecture: seed
  ik_refine_steps: 16           # damped least-squares steps on the analytic FK inside ik.onnx (0: the network alone)
  ik_refine_seeds: 16           # fixed joint-box starts refined beside the network's guess; the best is returned
  ik_refine_damping: 0.001      # their damping (lambda)
  ik_refine_retry_seeds: 48     # more fixed starts, refined only for the poses still beyond ik_tolerance_m after those
  ik_tolerance_m: 0.001         # ik.onnx's 2nd output no_solution: true where FK(IK) misses by more than this ...
  ik_tolerance_deg: 1.0         # ... or by more than this angle (deg); analytic FK of the label robot
  calibrated_robot: ""          # label_source calibrated: a calibration's robot.yaml or folder ("": <run>/calibration)
qa:                             # when the QA report's verdict says NEEDS ATTENTION (pipeline/report/qa.py: QaParams)
  min_accepted_share: 0.7       # accepted / all frames below this
  gate_margin_m: 0.005          # "just above the gate": allow_rmse < RMSE <= allow_rmse + this
  max_near_gate_share: 0.1      # share of gated frames just above the gate, above this
  min_split_trajectories: 3     # per split, fewer trajectories than this
  min_split_frames: 50          # per split, fewer accepted frames than this
  offset_min_m: 0.005           # camera-minus-FK mean on an axis at least this large ...
  offset_min_ratio: 2.0         # ... and this many std: "systematic offset: calibrate"
  constant_joint_std_rad: 0.001 # a joint whose std over accepted frames is below this never moved
  max_failed_recordings: 0      # more failed recordings than this
  allow_camera_from_params: false   # camera pose from camera.world_to_camera_link instead of /tf_static
calibrate:                      # armpipe calibrate / the calibrate stage (pipeline/calibration/fit.py: CalibrateParams)
  enabled: false                # run it in `armpipe run` even when no stage asks for `calibrated`
  loss: cauchy                  # robust loss (linear | soft_l1 | huber | cauchy | arctan): wrong detections weigh ~0
  f_scale_m: 0.002              # residual (m) beyond which the loss turns robust
  fit: [camera, time_offset, joint_offset, a, alpha, d, tool]   # parameter groups to estimate
  max_time_offset_s: 0.1        # |camera time offset| bound and the residual-vs-offset scan's range
  time_offset_step_s: 0.001     # the scan's step
  min_moving_frames: 30         # fewer frames with the LED moving >= 2 cm/s: that recording's offset stays fixed
  holdout_fraction: 0.2         # share of trajectories held out (seeded, status-independent), never fitted
  seed: 42
  prior_length_m: 0.01          # prior std of a, d and the tool about nominal (weak; holds unobservable directions)
  prior_angle_rad: 0.02         # prior std of zero offsets and twists about nominal
  max_joint_gap_s: 0.1          # frames whose joints span a larger sample gap are not used
  max_frames: 50000             # more usable frames than this: an even subsample is fitted
  max_nfev: 100                 # least_squares evaluations per stage
  camera_moves: true            # look for camera moves (a bumped tripod) in the residuals: one camera pose per segment
  move_threshold: 40.0          # two-segment statistic above which a step is a camera move (docs/calibration.md)
