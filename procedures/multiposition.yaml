# Multi-position static test (the paper's 27-position test, sec. IV.A).
#
# Three sweeps of 9 positions, 22.5 deg apart from 0 to 180 deg. In the x
# sweep the IMU starts with +x up and turns about its own z axis (held
# horizontal), so x and y go through gravity; likewise y turns about x and z
# about y. Attitudes leave the azimuth free, so the same file runs on a 3-axis
# table and on a 2-axis tilt-and-turn table.
procedure: multiposition
description: 27-position static calibration of accelerometers and gyro bias / g-sensitivity
tags: [multiposition]
defaults:
  position:
    settle: {tolerance: 0.01 deg, time: 1 s}
    record: 10 s
analyses: [calibration]
steps:
  - sweep:
      variable: angle
      values: {from: 0 deg, to: 180 deg, step: 22.5 deg}
      steps:
        - position:
            name: "x sweep ${angle}"
            attitude: {up: +x, tilt_about: +z, tilt: $angle}
  - sweep:
      variable: angle
      values: {from: 0 deg, to: 180 deg, step: 22.5 deg}
      steps:
        - position:
            name: "y sweep ${angle}"
            attitude: {up: +y, tilt_about: +x, tilt: $angle}
  - sweep:
      variable: angle
      values: {from: 0 deg, to: 180 deg, step: 22.5 deg}
      steps:
        - position:
            name: "z sweep ${angle}"
            attitude: {up: +z, tilt_about: +y, tilt: $angle}
