"""The LED in the color image (detection, tracking, the FK projection) and the depth at it (deprojection)."""
