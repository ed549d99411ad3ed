# Choosing the forgetting factors of `rls` and `pooled` for experiments/beyond/table2_beyond.yaml
# on synthetic nights NOT used in the final table: the same three classes drawn with another
# seed (ensemble.seed 101; table2 uses 1), so the chosen lambda is not tuned on the reported
# turbulence. All candidates run on the same turbulence and noise (common random numbers);
# pick, per kind, the lambda with the lowest ratio_to_ideal averaged over the six cases.
# Run on a 32 x 32 sub-grid (--set system.n=32), mean ratio to the ideal:
#   rls 0.995 1.348, 0.999 1.109, 0.9995 1.099 (chosen);
#   pooled 0.8 1.136, 0.9 1.060, 0.95 1.026, 0.99 1.003 (chosen).
# With noise dominating the lag error, longer memories win on these slowly varying nights; at
# a sudden jump the shorter pooled memory (0.95, experiments/beyond/jump.yaml) settles faster.
name: forgetting_sweep
description: Forgetting-factor sweep for rls and pooled on held-out synthetic nights
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: [24.0, 80.0], wind_direction: 0.0, backend: torch}
wind:     {model: night, night: [2007-06-15, 2008-05-09, 2006-11-22], section: 3.0}
ensemble: {realisations: 2, seed: 101}
predictors:
  - {name: rls_0.995,   kind: rls,    spatial: 3, temporal: 5, forgetting: 0.995}
  - {name: rls_0.999,   kind: rls,    spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: rls_0.9995,  kind: rls,    spatial: 3, temporal: 5, forgetting: 0.9995}
  - {name: pooled_0.8,  kind: pooled, spatial: 3, temporal: 5, forgetting: 0.8}
  - {name: pooled_0.9,  kind: pooled, spatial: 3, temporal: 5, forgetting: 0.9}
  - {name: pooled_0.95, kind: pooled, spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: pooled_0.99, kind: pooled, spatial: 3, temporal: 5, forgetting: 0.99}
  - {name: ideal,       kind: ideal,  spatial: 3, temporal: 5}
analysis: {window: [1.0, 3.0]}
outputs:  {dir: outputs/forgetting_sweep, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
