"""Pure numerical functions and frozen result types: Earth model, table
kinematics, the IMU error model, reference inputs, segmentation, least
squares and the deterministic calibration. Nothing here does I/O."""
