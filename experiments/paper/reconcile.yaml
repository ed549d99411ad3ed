name: reconcile
description: >-
  The paper's Table 2 cases on the paper's own generator (hcipy's infinite layer on the
  phase-point grid, 1, 2 and 4 pixels per pitch) at the stated noise (0.02 of C(0)) and at a low
  noise (1e-4 of C(0)), each classical variant, with the ideal built from the generator's own
  measured statistics. Compare with table2.yaml (the exact strip) to see which assumption moves
  which entry.
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: [0.02, 1.0e-4], noise_reference: point}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: [24.0, 80.0], wind_direction: 0.0, backend: hcipy, oversampling: [1, 2, 4], statistics: generator}
wind:     {model: night, night: [2007-06-15, 2008-05-09, 2006-11-22], section: 5.0}
ensemble: {realisations: 6, seed: 1}
predictors:
  - {name: classical,      kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: classical_pool, kind: classical,   spatial: 1, temporal: 1, train: 0.05, pool: true}
  - {name: batch,          kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting,     kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: ideal,          kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/reconcile, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
