# The virtual bench's station. Start it with `bench simulate`, then:
#   bench run procedures/quick-calibration.yaml --station stations/virtual-bench.yaml
# `port: virtual-bench` and `virtual-bench://imu1` name your own running bench simulate
# (its free port and pty, found in your folder when the run connects: docs/virtual-bench.md),
# so the same file serves every user of the machine and never reaches another user's bench.
# simulated-3axis served by `bench simulate` over Modbus TCP and STIM300 ptys;
# the IMUs' true errors stay inside the virtual bench, as a real unit's do.
station: simulated-3axis-virtual
description: Built-in simulated bench (paper's 3-axis table and IMU), over Modbus
  and STIM300 (bench simulate)
site:
  latitude: 39.93 deg
  height: 938 m
table:
  backend: modbus
  model: 3-axis motion simulator
  heading: 0 deg
  state_rate: 100 Hz
  in_position_window: 0.001 deg
  at_rate_window: 0.01 deg/s
  axes:
  - name: outer
    axis: +z
    range: continuous
    rate_limit: 500 deg/s
    acceleration_limit: 300 deg/s^2
  - name: middle
    axis: +y
    range: continuous
    rate_limit: 500 deg/s
    acceleration_limit: 500 deg/s^2
  - name: inner
    axis: +x
    range: continuous
    rate_limit: 1000 deg/s
    acceleration_limit: 1000 deg/s^2
  modbus:
    transport: tcp
    host: 127.0.0.1
    port: virtual-bench
    unit: 1
    timeout: 0.5 s
    watchdog: 1 s
    word_order: big
imus:
- name: imu1
  serial: SIM-0001
  backend: stim300
  model: tactical MEMS (paper Tables I-III)
  sample_rate: 1000 Hz
  mount:
    x: +x
    y: +y
    z: +z
  lever_arm:
  - 0 m
  - 0 m
  - 0 m
  stim300:
    port: virtual-bench://imu1
    baudrate: 921600
    datagram: '0x93'
    accelerometer_range: 10 g
