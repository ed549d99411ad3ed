# Paper Fig. 8: measurement noise 0.5 x the turbulence variance (25 x the baseline 1/50), on
# the varying-speed night. The reference variance is C(0) (system.noise_reference: point).
name: noise
description: Noise 0.5 x the phase variance under varying wind (paper Fig. 8)
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.5, noise_reference: point}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: night, night: 2007-06-15, section: 5.0}
ensemble: {realisations: 6, seed: 8}
predictors:
  - {name: classical,  kind: classical,   spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/noise, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
