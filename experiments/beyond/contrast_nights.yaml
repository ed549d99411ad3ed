# Beyond the paper: what prediction buys a high-contrast imager on the Table 2 nights at the
# paper's scale (74 x 74 points, 0.5 m pitch, 5 s sections, the paper's noise, L0 = 24 m), against
# the baselines high-contrast users publish: no prediction (hold) and a closed-loop integrator
# (gain picked per realisation over its first 0.5 s). Every ratio and contrast gain is to the
# integrator (analysis.reference); gains over the hold follow from the same dataset
# (README, "Contrast on the Table 2 nights"). The halo of every 10th frame of the window.
name: contrast_nights
description: Contrast and gains over hold and integrator on the Table 2 nights (74 x 74, L0 = 24 m)
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: night, night: [2007-06-15, 2008-05-09, 2006-11-22], section: 5.0}
ensemble: {realisations: 6, seed: 1}
predictors:
  - {name: hold,       kind: hold}
  - {name: integrator, kind: integrator, gain: auto, leak: 0.0, train: 0.5}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
analysis: {reference: integrator}
outputs:  {dir: outputs/contrast_nights, figures: true, contrast: {every: 10}}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
