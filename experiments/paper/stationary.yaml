# Paper Fig. 4: stationary frozen flow at 10 m/s. Left: s5t1 batch and recursive coefficient
# maps of the central point (outputs.snapshots); right: mean RMS with 1 sigma bands of s1t1
# (classical), s5t1 batch and s5t1 recursive over 10 realisations. The s3t5 ideal is an extra:
# its ratio to the classical is the stationary gap that Table 2's conclusion 3 compares with.
name: stationary
description: Stationary turbulence at 10 m/s, s5t1 batch and recursive LMMSE vs s1t1 (paper Fig. 4)
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: constant, speed: 10.0, duration: 5.0}
ensemble: {realisations: 10, seed: 4}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,     kind: batch,     spatial: 5, temporal: 1, train: 2.5}
  - {name: recursive, kind: rls,       spatial: 5, temporal: 1, forgetting: 1.0}
  - {name: ideal,     kind: ideal,     spatial: 3, temporal: 5}
outputs:  {dir: outputs/stationary, figures: true, probes: [[37, 37]], snapshots: [4.99]}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
