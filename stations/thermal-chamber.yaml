# The built-in simulated bench inside a simulated thermal chamber, its IMU's
# errors moving with its temperature: for procedures/thermal.yaml.
#
#   bench plan procedures/thermal.yaml --station stations/thermal-chamber.yaml
#   bench run procedures/thermal.yaml --station stations/thermal-chamber.yaml
#
# The IMU at 200 Hz: an 8-hour thermal calibration at 1 kHz would write a
# 2.5 GB run file; its positions average 10 s, so 200 Hz costs their means
# little. The temperature coefficients are of a MEMS unit (0.05 mg/K and 20
# ppm/K for the accelerometer, 0.005 deg/s/K and 50 ppm/K for the gyro, and
# a second order over the chamber's range); the chamber a benchtop one.
station: simulated-3axis-chamber
description: Built-in simulated bench in a simulated thermal chamber (-40 to 85 degC)
site:
  latitude: 39.93 deg
  height: 938 m
table:
  backend: simulated
  model: 3-axis motion simulator
  heading: 0 deg
  state_rate: 100 Hz
  in_position_window: 0.001 deg
  at_rate_window: 0.01 deg/s
  axes:
    - {name: outer, axis: +z, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 300 deg/s^2}
    - {name: middle, axis: +y, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 500 deg/s^2}
    - {name: inner, axis: +x, range: continuous, rate_limit: 1000 deg/s, acceleration_limit: 1000 deg/s^2}
  simulation:
    servo_frequency: 8 Hz
    servo_damping: 0.6
imus:
  - name: imu1
    serial: SIM-0001
    backend: simulated
    model: tactical MEMS (paper Tables I-III)
    sample_rate: 200 Hz
    mount: {x: +x, y: +y, z: +z}
    lever_arm: [0 m, 0 m, 0 m]
    simulation:
      temperature: 25 degC
      temperature_noise: 0.02 K      # its sensor reports it with this 1-sigma white noise
      thermal:
        reference: 25 degC
        accelerometer:
          bias: [[0.05 mg/K, -0.04 mg/K, 0.03 mg/K], [0.5 ug/K^2, 0.2 ug/K^2, -0.3 ug/K^2]]
          scale_factor: [[20 ppm/K, -15 ppm/K, 10 ppm/K], [0.1 ppm/K^2, 0.05 ppm/K^2, -0.08 ppm/K^2]]
          misalignment: [{xy: 2 urad/K, zx: -1 urad/K}]
        gyroscope:
          bias: [[0.005 deg/s/K, -0.004 deg/s/K, 0.003 deg/s/K], [2e-5 deg/s/K^2, -1e-5 deg/s/K^2, 3e-5 deg/s/K^2]]
          scale_factor: [[50 ppm/K, -30 ppm/K, 40 ppm/K]]
      accelerometer:
        bias: [349.66 mg, 346.36 mg, 250.18 mg]
        scale_factor: [3916 ppm, 3284 ppm, 4733 ppm]
        misalignment: {xy: 3.9824 mrad, xz: 0.6601 mrad, yx: 1.6875 mrad, yz: 0.8487 mrad, zx: 2.5776 mrad, zy: 2.7814 mrad}
        bias_instability: 0.5 mg
        correlation_time: 1 s
        noise_density: 0.00027 g/sqrt(Hz)
      gyroscope:
        bias: [1.1464 deg/s, 1.1241 deg/s, 1.6820 deg/s]
        scale_factor: [10817 ppm, 9124 ppm, 15529 ppm]
        misalignment: {xy: 7.5879 mrad, xz: 3.3769 mrad, yx: 5.6617 mrad, yz: 6.3705 mrad, zx: 7.5009 mrad, zy: 3.8084 mrad}
        g_sensitivity: [0.05 deg/s/g, 0.05 deg/s/g, 0.05 deg/s/g]
        bias_instability: 0.005 deg/s
        correlation_time: 15 s
        noise_density: 0.0015 deg/s/sqrt(Hz)
chamber:
  backend: simulated
  model: simulated benchtop chamber
  range: {low: -40 degC, high: 85 degC}
  heat_rate: 4 degC/min
  cool_rate: 2 degC/min
  safe_setpoint: 23 degC
  simulation: {air_time_constant: 1 min, dut_time_constant: 12 min, self_heating: 2.5 K}
