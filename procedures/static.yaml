# One long static recording for noise analysis (Allan variance, Gauss-Markov
# bias instability). Level, z up. Two hours on hardware; the simulated bench
# runs it in well under a minute.
procedure: static
description: 2 h static recording for stochastic error characterisation
tags: [noise]
analyses: [noise]
steps:
  - position:
      name: level, z up
      attitude: {up: +z}
      settle: {tolerance: 0.01 deg, time: 5 s}
      record: 2 h
