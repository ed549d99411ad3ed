# Beyond the paper: two frozen-flow layers, a ground layer (60 % of Cn², 8 m/s toward 0°,
# ARTFIMA speed) and a high layer (40 %, 20 m/s toward 120°, L0 40 m), each with its own
# speed and direction; r0 stays the total (r0_l = r0 f_l^(-3/5)). The ideal uses the layered
# covariance at every frame's true layer velocities; scheduled and the learning kinds see
# only the measurements (scheduled estimates one effective speed at the initial direction).
name: layers
description: Ground and high layer with different speeds and directions, every predictor
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere:
  r0: 0.13
  r0_wavelength: 5.0e-7
  L0: 24.0
  layers:
    - {fraction: 0.6, wind: {model: artfima, mean: 8.0, std: 2.0, direction: 0.0}}
    - {fraction: 0.4, L0: 40.0, wind: {model: constant, speed: 20.0, direction: 120.0}}
wind:     {duration: 5.0}     # a layered run takes only its length from the top-level wind
ensemble: {realisations: 4, seed: 1}
predictors:
  - {name: classical,  kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/layers, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
