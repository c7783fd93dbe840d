# The built-in simulated station, used when `bench run` gets no --station.
#
# A 3-axis rate table like the Acutronic table of the paper (outer axis
# vertical, then middle and inner, all on slip rings) and one tactical-grade
# MEMS IMU whose true errors are the paper's Table I (gyroscope), Table II
# (accelerometer) and Table III (stochastic) values, sampled at 1 kHz.
# The site is Ankara, where the paper's bench stood.
station: simulated-3axis
description: Built-in simulated bench (paper's 3-axis table and IMU)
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
    sample_rate: 1000 Hz
    mount: {x: +x, y: +y, z: +z}
    lever_arm: [0 m, 0 m, 0 m]
    simulation:
      temperature: 25 degC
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
