# Acceptance limits for the paper's IMU class: a tactical-grade MEMS IMU
# (the built-in simulated unit: gyro bias ~1.1-1.7 deg/s, scale factors
# ~1 %, misalignments up to ~8 mrad; Table III noise). Limits are what a
# calibration of such a unit must achieve and what its raw errors may be.
limits: tactical-mems
model: tactical MEMS (paper Tables I-III)
# ISO 14253-1 / ILAC-G8 guarded acceptance: pass only with the 2-sigma band inside the limits
decision_rule: {rule: guarded, k: 2}
parameters:
  accel.bias: {compare: GELE, low: -1000 mg, high: 1000 mg, marginal: 10 %}
  accel.bias_sigma: {compare: LE, high: 0.25 mg}
  accel.scale_factor: {compare: GELE, low: -20000 ppm, high: 20000 ppm, marginal: 10 %}
  accel.scale_factor_sigma: {compare: LE, high: 230 ppm}
  accel.misalignment: {compare: GELE, low: -20 mrad, high: 20 mrad, marginal: 10 %}
  accel.misalignment_sigma: {compare: LE, high: 0.24 mrad}
  accel.residual: {compare: LE, high: 2 mg}
  gyro.bias: {compare: GELE, low: -5 deg/s, high: 5 deg/s, marginal: 10 %}
  gyro.bias_sigma: {compare: LE, high: 0.016 deg/s}
  gyro.scale_factor: {compare: GELE, low: -30000 ppm, high: 30000 ppm, marginal: 10 %}
  gyro.scale_factor_sigma: {compare: LE, high: 55 ppm}
  gyro.misalignment: {compare: GELE, low: -20 mrad, high: 20 mrad, marginal: 10 %}
  gyro.misalignment_sigma: {compare: LE, high: 0.015 mrad}
  gyro.g_sensitivity: {compare: GELE, low: -0.2 deg/s/g, high: 0.2 deg/s/g}
  gyro.g_sensitivity_sigma: {compare: LE, high: 0.0026 deg/s/g}
  gyro.residual: {compare: LE, high: 0.05 deg/s}
  gyro.noise_density: {compare: LE, high: 0.003 deg/s/sqrt(Hz), marginal: 10 %}
  gyro.gauss_markov_sigma: {compare: LE, high: 0.01 deg/s}
  accel.noise_density: {compare: LE, high: 500 ug/sqrt(Hz), marginal: 10 %}
  accel.gauss_markov_sigma: {compare: LE, high: 1 mg}
