# Beyond the paper: the Table 2 cases (same seed, so the same turbulence and noise as
# experiments/paper/table2.yaml) with the pooled and scheduled predictors added. The
# forgetting factors of forgetting_tuned (rls, 0.9995) and pooled (0.99) are the best of
# experiments/beyond/forgetting_sweep.yaml on held-out nights (seed 101, 32 x 32 grid: mean
# ratio to the ideal 1.099 and 1.003); `forgetting` keeps the paper's 0.999.
# It contains every predictor of table2.yaml unchanged, so its dataset also gives Table 2;
# classical_pooled is the s1t1 classical with one gain per realisation (the per-point
# 50-frame gains scatter with the phase at training time; the paper does not say which).
name: table2_beyond
description: The Table 2 cases with the pooled and scheduled predictors added (beyond the paper)
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: [24.0, 80.0], wind_direction: 0.0, backend: torch}
wind:     {model: night, night: [2007-06-15, 2008-05-09, 2006-11-22], section: 5.0}
ensemble: {realisations: 6, seed: 1}
predictors:
  - {name: classical,  kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: classical_pooled, kind: classical, spatial: 1, temporal: 1, train: 0.05, pool: true}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: forgetting_tuned, kind: rls,   spatial: 3, temporal: 5, forgetting: 0.9995}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/table2_beyond, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
