# armpipe as DVC stages: `dvc repro` rebuilds exactly what changed (see docs/dvc.md and docs/archive.md).
# Stage outputs live under data/, trained models under models/, QA under qa/.
# Each stage's code deps are the import closure of its entry point (scripts/dvc_yaml.py writes them from
# tests/dvc_deps.py; a test fails when one is missing here), plus schemas/ and the robot files.
# ingest, sync and locate run once per recording (foreach over archive.yaml, which `armpipe dvc-stages`
# writes from the recordings folder): adding a recording runs its own three and the batch-level stages.
vars:
  - archive.yaml
stages:
  ingest:
    foreach: ${archive}
    do:
      cmd: armpipe ingest '${item.path}' --params params.yaml --out data/ingest
      deps:
        - ${item.path}
        - schemas
        - robots
        - pipeline/commands/ingest.py
        - pipeline/errors.py
        - pipeline/geometry/__init__.py
        - pipeline/geometry/kinematics.py
        - pipeline/geometry/robot.py
        - pipeline/geometry/transforms.py
        - pipeline/ingest/__init__.py
        - pipeline/ingest/evidence.py
        - pipeline/ingest/single_pass.py
        - pipeline/io/__init__.py
        - pipeline/io/atomic.py
        - pipeline/io/frame.py
        - pipeline/io/store.py
        - pipeline/io/tables.py
        - pipeline/logs.py
        - pipeline/params.py
        - pipeline/readers
        - pipeline/records.py
        - pipeline/resources.py
        - pipeline/run/__init__.py
        - pipeline/run/workers.py
        - pipeline/stages/__init__.py
        - pipeline/stages/ingest.py
        - pipeline/stats.py
        - pipeline/sync/__init__.py
        - pipeline/sync/stamps.py
        - pipeline/textsafe.py
        - pipeline/vision/__init__.py
        - pipeline/vision/depth.py
        - pipeline/vision/detect.py
        - pipeline/vision/imagesize.py
        - pipeline/vision/projection.py
        - pipeline/yamlfile.py
      params:
        - robot
        - topics
        - detect
        - camera.world_frame
        - camera.optical_frame
        - camera.world_to_camera_link
        - sync.depth_tolerance_s
        - sync.pairing_window_s
      outs:
        - data/ingest/${item.name}
  sync:
    foreach: ${archive}
    do:
      cmd: armpipe sync --ingest data/ingest --recording '${item.name}' --params params.yaml --out data/sync
      deps:
        - data/ingest/${item.name}
        - schemas
        - robots
        - pipeline/commands/sync.py
        - pipeline/errors.py
        - pipeline/geometry/__init__.py
        - pipeline/geometry/robot.py
        - pipeline/geometry/transforms.py
        - pipeline/io/__init__.py
        - pipeline/io/atomic.py
        - pipeline/io/frame.py
        - pipeline/io/store.py
        - pipeline/io/tables.py
        - pipeline/params.py
        - pipeline/records.py
        - pipeline/resources.py
        - pipeline/stages/__init__.py
        - pipeline/stages/sync.py
        - pipeline/stats.py
        - pipeline/sync/__init__.py
        - pipeline/sync/stamps.py
        - pipeline/textsafe.py
        - pipeline/yamlfile.py
      params:
        - sync
      outs:
        - data/sync/${item.name}
  locate:
    foreach: ${archive}
    do:
      cmd: armpipe locate --ingest data/ingest --recording '${item.name}' --params params.yaml --out data/locate
      deps:
        - data/ingest/${item.name}
        - schemas
        - robots
        - pipeline/commands/locate.py
        - pipeline/errors.py
        - pipeline/geometry/__init__.py
        - pipeline/geometry/kinematics.py
        - pipeline/geometry/robot.py
        - pipeline/geometry/transforms.py
        - pipeline/ingest/__init__.py
        - pipeline/ingest/evidence.py
        - pipeline/io/__init__.py
        - pipeline/io/atomic.py
        - pipeline/io/frame.py
        - pipeline/io/store.py
        - pipeline/io/tables.py
        - pipeline/params.py
        - pipeline/readers
        - pipeline/records.py
        - pipeline/resources.py
        - pipeline/stages/__init__.py
        - pipeline/stages/locate.py
        - pipeline/textsafe.py
        - pipeline/vision/__init__.py
        - pipeline/vision/depth.py
        - pipeline/vision/detect.py
        - pipeline/vision/expected.py
        - pipeline/vision/projection.py
        - pipeline/yamlfile.py
      params:
        - depth
        - camera
        - detect
      outs:
        - data/locate/${item.name}
  calibrate:
    cmd: armpipe calibrate --ingest data/ingest --sync data/sync --locate data/locate --params params.yaml --out data
    deps:
      - archive.yaml
      - data/ingest
      - data/sync
      - data/locate
      - schemas
      - robots
      - pipeline/calibration/__init__.py
      - pipeline/calibration/adopt.py
      - pipeline/calibration/fit.py
      - pipeline/calibration/moves.py
      - pipeline/commands/calibrate.py
      - pipeline/errors.py
      - pipeline/gate/__init__.py
      - pipeline/gate/checks.py
      - pipeline/geometry/__init__.py
      - pipeline/geometry/kinematics.py
      - pipeline/geometry/robot.py
      - pipeline/geometry/transforms.py
      - pipeline/io/__init__.py
      - pipeline/io/atomic.py
      - pipeline/io/frame.py
      - pipeline/io/store.py
      - pipeline/io/tables.py
      - pipeline/params.py
      - pipeline/records.py
      - pipeline/resources.py
      - pipeline/split/__init__.py
      - pipeline/split/dwells.py
      - pipeline/split/groups.py
      - pipeline/split/trajectories.py
      - pipeline/stages/__init__.py
      - pipeline/stages/calibrate.py
      - pipeline/stats.py
      - pipeline/sync/__init__.py
      - pipeline/sync/stamps.py
      - pipeline/textsafe.py
      - pipeline/yamlfile.py
    params:
      - calibrate
      - camera
      - sync
      - gate.model
      - gate.x_range
      - split
      - robot
      - dwells.calibrate_weights
      - dwells.min_frames
      - dwells.outlier_sigmas
    outs:
      - data/calibration
  gate:
    cmd: armpipe gate --ingest data/ingest --sync data/sync --locate data/locate --calibration data/calibration --params params.yaml --out data/gated.parquet
    deps:
      - archive.yaml
      - data/ingest
      - data/sync
      - data/locate
      - data/calibration
      - schemas
      - robots
      - pipeline/calibration/__init__.py
      - pipeline/calibration/adopt.py
      - pipeline/calibration/fit.py
      - pipeline/calibration/moves.py
      - pipeline/commands/gate.py
      - pipeline/errors.py
      - pipeline/gate/__init__.py
      - pipeline/gate/checks.py
      - pipeline/geometry/__init__.py
      - pipeline/geometry/kinematics.py
      - pipeline/geometry/robot.py
      - pipeline/geometry/transforms.py
      - pipeline/io/__init__.py
      - pipeline/io/atomic.py
      - pipeline/io/frame.py
      - pipeline/io/store.py
      - pipeline/io/summary.py
      - pipeline/io/tables.py
      - pipeline/params.py
      - pipeline/readers
      - pipeline/records.py
      - pipeline/resources.py
      - pipeline/split/__init__.py
      - pipeline/split/groups.py
      - pipeline/split/trajectories.py
      - pipeline/stages/__init__.py
      - pipeline/stages/gate.py
      - pipeline/stats.py
      - pipeline/sync/__init__.py
      - pipeline/sync/stamps.py
      - pipeline/textsafe.py
      - pipeline/vision/__init__.py
      - pipeline/vision/depth.py
      - pipeline/vision/expected.py
      - pipeline/yamlfile.py
    params:
      - robot
      - gate
      - camera
      - sync
      - topics
      - calibrate.enabled
    outs:
      - data/gated.parquet
      - data/gate_summary.json
  split:
    cmd: armpipe split --samples data/gated.parquet --params params.yaml --out data
    deps:
      - data/gated.parquet
      - schemas
      - robots
      - pipeline/commands/split.py
      - pipeline/errors.py
      - pipeline/geometry/__init__.py
      - pipeline/geometry/kinematics.py
      - pipeline/geometry/robot.py
      - pipeline/geometry/transforms.py
      - pipeline/io/__init__.py
      - pipeline/io/atomic.py
      - pipeline/io/frame.py
      - pipeline/io/store.py
      - pipeline/io/tables.py
      - pipeline/params.py
      - pipeline/records.py
      - pipeline/resources.py
      - pipeline/split/__init__.py
      - pipeline/split/dwells.py
      - pipeline/split/groups.py
      - pipeline/split/trajectories.py
      - pipeline/stages/__init__.py
      - pipeline/stages/split.py
      - pipeline/textsafe.py
      - pipeline/yamlfile.py
    params:
      - robot
      - split
      - dwells.min_frames
      - dwells.max_spread_m
      - dwells.outlier_sigmas
    outs:
      - data/samples.parquet
      - data/splits
      - data/dwells.parquet
  train:
    cmd: armpipe train --splits data/splits --params params.yaml --out models
    deps:
      - data/splits
      - data/calibration
      - data/dwells.parquet
      - schemas
      - robots
      - pipeline/calibration/__init__.py
      - pipeline/calibration/adopt.py
      - pipeline/calibration/fit.py
      - pipeline/calibration/moves.py
      - pipeline/errors.py
      - pipeline/geometry/__init__.py
      - pipeline/geometry/kinematics.py
      - pipeline/geometry/robot.py
      - pipeline/geometry/transforms.py
      - pipeline/io/__init__.py
      - pipeline/io/atomic.py
      - pipeline/io/frame.py
      - pipeline/io/tables.py
      - pipeline/learning/__init__.py
      - pipeline/learning/ik_refine.py
      - pipeline/learning/inputs.py
      - pipeline/learning/models.py
      - pipeline/learning/onnx_export.py
      - pipeline/learning/synth.py
      - pipeline/learning/train.py
      - pipeline/params.py
      - pipeline/resources.py
      - pipeline/split/__init__.py
      - pipeline/split/dwells.py
      - pipeline/split/groups.py
      - pipeline/split/trajectories.py
      - pipeline/stats.py
      - pipeline/textsafe.py
      - pipeline/yamlfile.py
    params:
      - train
      - robot
      - gate.model
      - dwells.train
    outs:
      - models
  evaluate:
    cmd: armpipe evaluate --models models --splits data/splits --params params.yaml --out data/eval
    deps:
      - models
      - data/splits
      - data/calibration
      - data/samples.parquet
      - schemas
      - robots
      - pipeline/calibration/__init__.py
      - pipeline/calibration/adopt.py
      - pipeline/calibration/fit.py
      - pipeline/calibration/moves.py
      - pipeline/errors.py
      - pipeline/geometry/__init__.py
      - pipeline/geometry/kinematics.py
      - pipeline/geometry/robot.py
      - pipeline/geometry/transforms.py
      - pipeline/io/__init__.py
      - pipeline/io/atomic.py
      - pipeline/io/frame.py
      - pipeline/io/tables.py
      - pipeline/learning/__init__.py
      - pipeline/learning/evaluate.py
      - pipeline/learning/ik_refine.py
      - pipeline/learning/inputs.py
      - pipeline/learning/models.py
      - pipeline/learning/onnx_export.py
      - pipeline/learning/synth.py
      - pipeline/learning/train.py
      - pipeline/params.py
      - pipeline/resources.py
      - pipeline/split/__init__.py
      - pipeline/split/dwells.py
      - pipeline/split/groups.py
      - pipeline/split/trajectories.py
      - pipeline/stats.py
      - pipeline/textsafe.py
      - pipeline/yamlfile.py
    params:
      - robot
      - train
      - gate.model
    outs:
      - data/eval/figures
      - data/eval/plots:  # plot data; how to draw it is the top-level plots: below
          cache: false
    metrics:
      - data/eval/headline.json:  # the short line: accepted share, median RMSE, FK/IK medians
          cache: false
      - data/eval/metrics.json:
          cache: false
  report:
    cmd: armpipe report --data data --params params.yaml --out qa --metrics data/eval/metrics.json
    deps:
      - archive.yaml
      - data/ingest
      - data/gate_summary.json
      - data/calibration
      - data/samples.parquet
      - data/eval/metrics.json
      - schemas
      - robots
      - pipeline/calibration/__init__.py
      - pipeline/calibration/adopt.py
      - pipeline/commands/report.py
      - pipeline/errors.py
      - pipeline/geometry/__init__.py
      - pipeline/geometry/robot.py
      - pipeline/geometry/transforms.py
      - pipeline/ingest/__init__.py
      - pipeline/ingest/evidence.py
      - pipeline/io/__init__.py
      - pipeline/io/atomic.py
      - pipeline/io/frame.py
      - pipeline/io/store.py
      - pipeline/io/summary.py
      - pipeline/io/tables.py
      - pipeline/params.py
      - pipeline/records.py
      - pipeline/report
      - pipeline/resources.py
      - pipeline/split/__init__.py
      - pipeline/split/dwells.py
      - pipeline/split/groups.py
      - pipeline/split/trajectories.py
      - pipeline/stats.py
      - pipeline/templates
      - pipeline/textsafe.py
      - pipeline/yamlfile.py
    params:
      - topics
      - camera
      - sync
      - gate
      - split
      - detect
      - depth
      - robot
      - qa
      - calibrate.enabled
      - dwells.min_frames
      - dwells.max_spread_m
      - dwells.outlier_sigmas
    outs:
      - qa

# Plot definitions over the evaluate stage's plot data. Offline (no CDN):
#   dvc plots show --html-template plot_templates/offline.html
# Histograms are bars (plot_templates/histogram.json: bins precomputed, bin start..bin_end), scatter axes fit the
# data (plot_templates/scatter.json); nothing is drawn against DVC's "step".
plots:
  - position_error_test:
      template: plot_templates/histogram.json
      title: position error, test split (FK model and FK(IK(pose)))
      x: error_mm
      x_label: position error (mm)
      y_label: rows
      y:
        data/eval/plots/position_error_hist_test.csv: [fk_position, ik_position]
  - orientation_error_test:
      template: plot_templates/histogram.json
      title: orientation error, test split (FK model and FK(IK(pose)))
      x: error_deg
      x_label: orientation error (deg)
      y_label: rows
      y:
        data/eval/plots/orientation_error_hist_test.csv: [fk_orientation, ik_orientation]
  - fk_x_pred_vs_true_test:
      template: plot_templates/scatter.json
      title: predicted vs true x, test split
      x: true_x_m
      x_label: true x (m)
      y_label: predicted x (m)
      y:
        data/eval/plots/pred_vs_true_test.csv: [fk_x_m, fk_of_ik_x_m]
  - fk_z_pred_vs_true_test:
      template: plot_templates/scatter.json
      title: predicted vs true z, test split
      x: true_z_m
      x_label: true z (m)
      y_label: predicted z (m)
      y:
        data/eval/plots/pred_vs_true_test.csv: [fk_z_m, fk_of_ik_z_m]
  - workspace_error_test:
      template: plot_templates/scatter.json
      title: position error over workspace x, test split
      x: x_m
      x_label: x (m)
      y_label: position error (mm)
      y:
        data/eval/plots/workspace_error_test.csv: [fk_position_error_mm, ik_position_error_mm]
