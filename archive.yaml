# Written by `armpipe dvc-stages` from params.yaml's `recordings` folder: one DVC stage instance per
# recording (dvc.yaml's foreach over `archive`). Run it again after adding or removing recordings.
archive:
  lab_session_demo: {name: lab_session_demo, path: recordings/lab_session_demo.mcap}
