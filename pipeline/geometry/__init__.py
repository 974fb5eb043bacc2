"""Rigid transforms, the arm's description (modified DH) and its forward kinematics."""
