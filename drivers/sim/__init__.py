"""The simulated world: one truth model of the table's motion from which every
simulated IMU on it takes its true angular rate and specific force."""
