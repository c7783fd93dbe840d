# The full calibration: the 27-position static test, then the 60-rate dynamic test.
procedure: calibration
description: Full deterministic calibration (multi-position static + multi-rate dynamic)
analyses: [calibration]
steps:
  - include: multiposition.yaml
  - include: multirate.yaml
