"""IMU drivers: the :class:`~drivers.imu.protocol.Imu` protocol and its backends."""
