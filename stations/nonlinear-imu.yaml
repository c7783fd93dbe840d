# The built-in simulated bench with an IMU whose scale factors are not
# straight lines: asymmetric (a different scale factor for positive and
# negative inputs) and nonlinear (quadratic and cubic departures), as IEEE
# Std 952 (gyros) and 1293 (accelerometers) define them. Everything else is
# the built-in station's. bench analyze reports the asymmetry and
# nonlinearity it finds (docs/calibration.md); the run's truth holds these.
#
#   bench run procedures/calibration.yaml --station stations/nonlinear-imu.yaml
#
station: simulated-3axis-nonlinear
description: Built-in simulated bench with an IMU of asymmetric, nonlinear scale factors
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
        linearity:   # relative departures of the output at full scale
          full_scale: 1 g
          asymmetry: [300 ppm, -200 ppm, 250 ppm]
          quadratic: [200 ppm, -150 ppm, 100 ppm]
          cubic: [-150 ppm, 100 ppm, 200 ppm]
      gyroscope:
        bias: [1.1464 deg/s, 1.1241 deg/s, 1.6820 deg/s]
        scale_factor: [10817 ppm, 9124 ppm, 15529 ppm]
        misalignment: {xy: 7.5879 mrad, xz: 3.3769 mrad, yx: 5.6617 mrad, yz: 6.3705 mrad, zx: 7.5009 mrad, zy: 3.8084 mrad}
        g_sensitivity: [0.05 deg/s/g, 0.05 deg/s/g, 0.05 deg/s/g]
        bias_instability: 0.005 deg/s
        correlation_time: 15 s
        noise_density: 0.0015 deg/s/sqrt(Hz)
        linearity:
          full_scale: 200 deg/s
          asymmetry: [400 ppm, -250 ppm, 150 ppm]
          quadratic: [150 ppm, -100 ppm, 80 ppm]
          cubic: [-300 ppm, 200 ppm, 250 ppm]
