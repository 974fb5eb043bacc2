# armpipe as DVC stages: `dvc repro` rebuilds exactly what changed (see README "Reproducible runs").
# Stage outputs live under data/, trained models under models/, QA under qa/.
stages:
  ingest:
    cmd: armpipe ingest --params params.yaml --out data/ingest
    deps:
      - recordings
      - robots
      - pipeline/ingest.py
      - pipeline/detect.py
      - pipeline/readers
      - pipeline/messages.py
    params:
      - recordings
      - robot
      - topics
      - detect
      - sync.depth_tolerance_s
      - sync.pairing_window_s
    outs:
      - data/ingest
  sync:
    cmd: armpipe sync --ingest data/ingest --params params.yaml --out data/sync
    deps:
      - data/ingest
      - pipeline/sync.py
    params:
      - sync.max_joint_gap_s
    outs:
      - data/sync
  detect:
    cmd: armpipe detect --ingest data/ingest --params params.yaml --out data/detect
    deps:
      - data/ingest
      - pipeline/depth.py
    params:
      - depth
      - camera
    outs:
      - data/detect
  gate:
    cmd: armpipe gate --ingest data/ingest --sync data/sync --detect data/detect --params params.yaml --out data/gated.parquet
    deps:
      - data/ingest
      - data/sync
      - data/detect
      - pipeline/gate.py
      - pipeline/kinematics.py
    params:
      - robot
      - gate
    outs:
      - data/gated.parquet
  split:
    cmd: armpipe split --samples data/gated.parquet --params params.yaml --out data
    deps:
      - data/gated.parquet
      - pipeline/split.py
    params:
      - split
    outs:
      - data/samples.parquet
      - data/splits
  train:
    cmd: armpipe train --splits data/splits --params params.yaml --out models
    deps:
      - data/splits
      - pipeline/train.py
      - pipeline/models.py
      - pipeline/export.py
    params:
      - train
      - robot
    outs:
      - models
  evaluate:
    cmd: armpipe evaluate --models models --splits data/splits --params params.yaml --out data/eval
    deps:
      - models
      - data/splits
      - pipeline/evaluate.py
    outs:
      - data/eval/figures
    metrics:
      - data/eval/metrics.json:
          cache: false
    plots:
      - data/eval/plots:
          cache: false
  report:
    cmd: armpipe report --data data --params params.yaml --out qa --metrics data/eval/metrics.json
    deps:
      - data/ingest
      - data/sync/figures.json
      - data/detect/figures.json
      - data/samples.parquet
      - data/eval/metrics.json
      - pipeline/report.py
    outs:
      - qa

# Plot definitions over the evaluate stage's plot data (`dvc plots show`; offline, pass --html-template).
plots:
  - position_error_test:
      x: error_mm
      y:
        data/eval/plots/position_error_hist_test.csv: [fk_position, ik_position]
  - orientation_error_test:
      x: error_deg
      y:
        data/eval/plots/orientation_error_hist_test.csv: [fk_orientation, ik_orientation]
  - fk_x_pred_vs_true_test:
      template: scatter
      x: true_x_m
      y:
        data/eval/plots/pred_vs_true_test.csv: [fk_x_m, fk_of_ik_x_m]
  - workspace_error_test:
      template: scatter
      x: x_m
      y:
        data/eval/plots/workspace_error_test.csv: [fk_position_error_mm, ik_position_error_mm]
