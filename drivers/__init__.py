"""Hardware behind small protocols: rate tables (:mod:`drivers.table`) and
IMUs (:mod:`drivers.imu`), each with interchangeable backends; the simulated
world they share lives in :mod:`drivers.sim`."""
