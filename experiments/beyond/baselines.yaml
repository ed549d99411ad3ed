# Beyond the paper: the baselines high-contrast users publish against — no prediction (hold)
# and the integrator of a closed loop (gain picked per realisation over its first 0.5 s,
# docs/physics.md "Baselines") — beside the paper's predictors, on the synthetic 2008-05-09
# night (fast, realistic frozen flow) at the paper's noise. Every ratio is to the integrator
# (analysis.reference: integrator, the first predictor of that kind). 32 x 32 points, 3
# realisations: a couple of minutes on 2 cores. outputs.contrast: the coronagraphic halo of
# every 10th frame of the window (contrast.png, halos.png, contrast_gain.png; README).
name: baselines
description: Hold and integrator baselines beside classical, forgetting and ideal s3t5 (ratios to the integrator)
system:   {n: 32, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02, noise_reference: point}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: night, night: 2008-05-09, section: 2.0}
ensemble: {realisations: 3, seed: 5}
predictors:
  - {name: hold,       kind: hold}
  - {name: integrator, kind: integrator, gain: auto, leak: 0.0, train: 0.5}
  - {name: classical,  kind: classical,  spatial: 1, temporal: 1, train: 0.05}
  - {name: forgetting, kind: rls,        spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: ideal,      kind: ideal,      spatial: 3, temporal: 5, speed_step: 0.25}
analysis: {reference: integrator}
outputs:  {dir: outputs/baselines, figures: true, snapshots: [1.99], contrast: {every: 10}}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
