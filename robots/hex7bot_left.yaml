# Hex7bot left arm: modified (Craig) DH, the lab's starting point.
# Link lengths are the nominal desktop-arm figures (base column 120 mm, upper arm 120 mm,
# forearm 130 mm with a 20 mm elbow offset, spherical wrist) and d_tool is the measured
# LED distance from the wrist centre. Real arms differ by a few mm and a few mrad: that is
# what the FK-vs-camera RMSE shows and what the learned models absorb.
name: left_arm
model: hex7bot   # the robot model (LeRobot's robot_type); name is this arm
dh_convention: modified
joints:
  - {name: joint_1, a: 0.0,  alpha: 0.0,                d: 0.12, offset: 0.0,                lower: -2.6, upper: 2.6}
  - {name: joint_2, a: 0.0,  alpha: -1.5707963267948966, d: 0.0,  offset: -1.5707963267948966, lower: -2.0, upper: 1.2}
  - {name: joint_3, a: 0.12, alpha: 0.0,                d: 0.0,  offset: 0.0,                lower: -2.2, upper: 1.6}
  - {name: joint_4, a: 0.02, alpha: -1.5707963267948966, d: 0.13, offset: 0.0,                lower: -2.6, upper: 2.6}
  - {name: joint_5, a: 0.0,  alpha: 1.5707963267948966,  d: 0.0,  offset: 0.0,                lower: -1.8, upper: 1.8}
  - {name: joint_6, a: 0.0,  alpha: -1.5707963267948966, d: 0.0,  offset: 0.0,                lower: -2.6, upper: 2.6}
tool: {xyz: [0.0, 0.0, 0.08], rpy: [0.0, 0.0, 0.0]}   # the red LED (TCP) in link 6
base: {xyz: [0.0, 0.2, 0.0], rpy: [0.0, 0.0, 0.0]}    # left arm base in the world frame
