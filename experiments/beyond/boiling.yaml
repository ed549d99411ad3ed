# Beyond the paper: boiling. Each Fourier mode of the screens evolves as an AR(1) process with
# correlation time T (atmosphere.boiling, exponent 0: every mode alike; docs/physics.md,
# "Boiling") on top of the frozen flow of the 2008-05-09 night (the fastest Table 2 night),
# L0 = 24 m, the paper's noise. T sweeps from .inf (the same spectral modes, frozen: the paired
# reference) through 1 s, 0.1 s and 0.01 s. The ideal, scheduled and analytic oracles use the
# exact space-time covariance under boiling; ratios are to the ideal, and the README gives them
# to the hold as well. A 32 x 32 sub-grid of the paper's 74 x 74 (same pitch), 6 realisations:
# minutes on 2 cores.
name: boiling
description: Predictors under boiling turbulence (T = inf, 1, 0.1, 0.01 s) on the 2008-05-09 night
system:   {n: 32, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch,
             boiling: {timescale: [.inf, 1.0, 0.1, 0.01], exponent: 0.0}}
wind:     {model: night, night: 2008-05-09, section: 5.0}
ensemble: {realisations: 6, seed: 11}
predictors:
  - {name: hold,       kind: hold}
  - {name: classical,  kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/boiling, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
