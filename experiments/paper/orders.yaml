# Paper Fig. 5: recursive LMMSE of several spatio-temporal orders converging from scratch,
# then a 7 m/s jump in wind speed (5 -> 12 m/s at 5 s).
name: orders
description: Convergence of recursive LMMSE orders, then a 7 m/s wind jump (paper Fig. 5)
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: jump, v0: 5.0, v1: 12.0, t_jump: 5.0, duration: 10.0}
ensemble: {realisations: 10, seed: 5}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.05}
  - {name: s1t5,      kind: rls,       spatial: 1, temporal: 5}
  - {name: s3t1,      kind: rls,       spatial: 3, temporal: 1}
  - {name: s3t3,      kind: rls,       spatial: 3, temporal: 3}
  - {name: s3t5,      kind: rls,       spatial: 3, temporal: 5}
  - {name: s5t1,      kind: rls,       spatial: 5, temporal: 1}
outputs:  {dir: outputs/orders, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
