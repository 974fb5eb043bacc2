"""The gate: RMSE of FK against the camera's LED, and the one status of each frame."""
