# Beyond the paper: the varying-direction night (Table 1, 2006-11-22: slow wind, direction
# "± 100°") with its direction swings simulated. wind.direction_model night makes the preset's
# direction an Ornstein–Uhlenbeck wander (σ = 50°, τ = 10 s; mcengine.wind.direction argues
# it from the paper), and the screens follow the turning path exactly (spectral sum,
# mcengine.turbulence.spectral). `speed_only` is the same night with a constant direction
# (the paper's simulation), same seed, for the side-by-side ratios. The ideal follows every
# frame's true wind vector (observe_wind); scheduled estimates a speed only and designs at the
# initial direction, pooled estimates everything from the data.
name: direction
description: Varying-direction night 2006-11-22 with direction swings, every predictor
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: night, night: 2006-11-22, section: 5.0, direction_model: [night, constant]}
ensemble: {realisations: 4, seed: 1}
predictors:
  - {name: classical,  kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/direction, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
