# The simulated line's limits after a limits change (docs/production-data.md, "What would
# every unit of the last year look like re-analysed?"): line-limits.yaml with the
# misalignment limits widened from +-6 to +-8 mrad, for bench reanalyze --limits.
limits: line-example-v2
model: tactical MEMS (paper Tables I-III)
decision_rule: {rule: guarded, k: 2}
parameters:
  accel.bias: {compare: GELE, low: -600 mg, high: 600 mg}
  accel.scale_factor: {compare: GELE, low: -8000 ppm, high: 8000 ppm}
  accel.misalignment: {compare: GELE, low: -8 mrad, high: 8 mrad}
  accel.residual: {compare: LE, high: 3 mg}
  gyro.bias: {compare: GELE, low: -3 deg/s, high: 3 deg/s}
  gyro.scale_factor: {compare: GELE, low: -16000 ppm, high: 16000 ppm}
  gyro.scale_factor_sigma: {compare: LE, high: 40 ppm}
  gyro.misalignment: {compare: GELE, low: -8 mrad, high: 8 mrad}
  gyro.g_sensitivity: {compare: GELE, low: -0.1 deg/s/g, high: 0.1 deg/s/g}
  gyro.residual: {compare: LE, high: 0.05 deg/s}
