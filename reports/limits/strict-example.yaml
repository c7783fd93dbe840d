# A strict example: navigation-grade expectations that the paper's tactical
# MEMS unit cannot meet (its raw biases, scale factors and misalignments are
# far too large, and so is its noise). Used to show a FAIL with margins.
limits: strict-example
model: navigation-grade IMU (example)
# ISO 14253-1 / ILAC-G8 guarded acceptance: pass only with the 2-sigma band inside the limits
decision_rule: {rule: guarded, k: 2}
parameters:
  accel.bias: {compare: GELE, low: -10 mg, high: 10 mg}
  accel.scale_factor: {compare: GELE, low: -500 ppm, high: 500 ppm}
  accel.misalignment: {compare: GELE, low: -1 mrad, high: 1 mrad}
  accel.bias_sigma: {compare: LE, high: 0.25 mg, marginal: 20 %}
  gyro.bias: {compare: EQT, nominal: 0 deg/s, tolerance: 0.1 deg/s}
  gyro.scale_factor: {compare: GTLT, low: -1000 ppm, high: 1000 ppm}
  gyro.misalignment: {compare: GELE, low: -1 mrad, high: 1 mrad}
  gyro.g_sensitivity: {compare: LE, high: 0.01 deg/s/g}
  gyro.bias_sigma: {compare: LE, high: 0.016 deg/s}
  gyro.noise_density: {compare: LE, high: 0.0005 deg/s/sqrt(Hz), required: true}
