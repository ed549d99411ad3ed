# Turbulence validation: before trusting any predictor result, check the screens. The run
# itself is a plain constant-wind experiment; outputs.turbulence makes the report redraw the
# screens of each case (same seed) and plot simulated vs von Kármán D(r) and D(τ) with 1σ bands
# (turbulence_L0-<L0>.png), as the paper's statistics must hold at 1-10 ms.
name: turbulence
description: Simulated vs theoretical structure functions at 12 m/s, L0 = 24 and 80 m
system:   {n: 32, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: [24.0, 80.0], wind_direction: 0.0, backend: torch}
wind:     {model: constant, speed: 12.0, duration: 4.0}
ensemble: {realisations: 6, seed: 2}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.05}
outputs:  {dir: outputs/turbulence, figures: true, turbulence: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
