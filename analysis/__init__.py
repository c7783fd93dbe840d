"""Pure numerical functions and frozen result types: Earth model, table
kinematics, the IMU error model. Nothing here does I/O."""
