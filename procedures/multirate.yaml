# Multi-rate dynamic test (the paper's sec. IV.B): for each IMU axis, aligned
# with the table's vertical rate axis, 20 rates (10 positive, 10 negative, up
# to 200 deg/s, signs alternating so a slow bias drift stays out of the fitted
# scale factors). Each rate is recorded for at least 10 s rounded up to whole
# revolutions, so the horizontal Earth rate and any rotating g-term average
# out over the recording.
procedure: multirate
description: 60-rate dynamic calibration of gyro scale factor and misalignment
tags: [multirate]
defaults:
  position:
    settle: {tolerance: 0.01 deg, time: 1 s}
    record: 0 s
  rate:
    acceleration: 100 deg/s^2
    settle: {tolerance: 0.05 deg/s, time: 1 s}
    record: 10 s
    whole_revolutions: true
steps:
  - position: {name: "x axis up", attitude: {up: +x}}
  - sweep:
      variable: r
      values: {from: 20 deg/s, to: 200 deg/s, step: 20 deg/s}
      both_signs: true
      steps:
        - rate: {about: +x, rate: $r}
  - position: {name: "y axis up", attitude: {up: +y}}
  - sweep:
      variable: r
      values: {from: 20 deg/s, to: 200 deg/s, step: 20 deg/s}
      both_signs: true
      steps:
        - rate: {about: +y, rate: $r}
  - position: {name: "z axis up", attitude: {up: +z}}
  - sweep:
      variable: r
      values: {from: 20 deg/s, to: 200 deg/s, step: 20 deg/s}
      both_signs: true
      steps:
        - rate: {about: +z, rate: $r}
