# The full calibration on a 2-axis tilt-and-turn table: the 27 positions of
# multiposition.yaml and the 60 rates of multirate.yaml, in three fixture
# stages, one per IMU axis.
#
# For tables whose turn axis (continuous) is the platform's z axis and whose
# tilt axis is the platform's x axis at the home position, in either order:
# turn outer and tilt inner, or tilt outer and turn inner. Only the turn axis
# can carry the rates, so each stage first re-mounts the IMU (a prompt with
# `fixture`): the stage's axis along the turn axis (platform +z) for its 20
# rates, and the axis its 9-position sweep turns about along the tilt axis
# (platform +x), which puts every sweep position within reach of the tilt.
procedure: calibration-2axis
description: Full deterministic calibration on a 2-axis tilt-and-turn table (three fixture changes)
tags: [multiposition, multirate, 2-axis]
analyses: [calibration]
defaults:
  position:
    settle: {tolerance: 0.01 deg, time: 1 s}
    record: 10 s
  rate:
    acceleration: 100 deg/s^2
    settle: {tolerance: 0.05 deg/s, time: 1 s}
    record: 10 s
    whole_revolutions: true
steps:
  - prompt:
      name: fixture x
      message: "Mount the IMU with its x axis along the turn axis (platform +z), its z axis along the tilt axis (platform +x)"
      fixture: {mount: {x: +z, y: -y, z: +x}}
  - sweep:
      variable: angle
      values: {from: 0 deg, to: 180 deg, step: 22.5 deg}
      steps:
        - position: {name: "x sweep ${angle}", attitude: {up: +x, tilt_about: +z, tilt: $angle}}
  - position: {name: "x axis up", attitude: {up: +x}, record: 0 s}
  - sweep:
      variable: r
      values: {from: 20 deg/s, to: 200 deg/s, step: 20 deg/s}
      both_signs: true
      steps:
        - rate: {about: +x, rate: $r}

  - prompt:
      name: fixture y
      message: "Mount the IMU with its y axis along the turn axis (platform +z), its x axis along the tilt axis (platform +x)"
      fixture: {mount: {x: +x, y: +z, z: -y}}
  - sweep:
      variable: angle
      values: {from: 0 deg, to: 180 deg, step: 22.5 deg}
      steps:
        - position: {name: "y sweep ${angle}", attitude: {up: +y, tilt_about: +x, tilt: $angle}}
  - position: {name: "y axis up", attitude: {up: +y}, record: 0 s}
  - sweep:
      variable: r
      values: {from: 20 deg/s, to: 200 deg/s, step: 20 deg/s}
      both_signs: true
      steps:
        - rate: {about: +y, rate: $r}

  - prompt:
      name: fixture z
      message: "Mount the IMU with its z axis along the turn axis (platform +z), its y axis along the tilt axis (platform +x)"
      fixture: {mount: {x: -y, y: +x, z: +z}}
  - sweep:
      variable: angle
      values: {from: 0 deg, to: 180 deg, step: 22.5 deg}
      steps:
        - position: {name: "z sweep ${angle}", attitude: {up: +z, tilt_about: +y, tilt: $angle}}
  - position: {name: "z axis up", attitude: {up: +z}, record: 0 s}
  - sweep:
      variable: r
      values: {from: 20 deg/s, to: 200 deg/s, step: 20 deg/s}
      both_signs: true
      steps:
        - rate: {about: +z, rate: $r}
