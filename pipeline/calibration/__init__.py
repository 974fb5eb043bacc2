"""Calibration from the recordings: camera extrinsics, clock offsets and the arm's DH."""
