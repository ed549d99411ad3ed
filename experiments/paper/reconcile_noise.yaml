name: reconcile_noise
description: >-
  The paper's Table 2 cases on the exact strip across the noise definition and level: the
  stated 1/50 of C(0) (point reference) and of the piston-removed pupil variance, and a scan
  down to 1e-5, each classical variant. With reconcile.yaml (the hcipy generator) it maps which
  assumption moves which Table 2 entry (python -m mcengine.reconcile).
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: [0.02, 1.0e-3, 1.0e-4, 1.0e-5], noise_reference: [point, pupil]}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: [24.0, 80.0], wind_direction: 0.0, backend: torch}
wind:     {model: night, night: [2007-06-15, 2008-05-09, 2006-11-22], section: 5.0}
ensemble: {realisations: 6, seed: 1}
predictors:
  - {name: classical,      kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: classical_pool, kind: classical,   spatial: 1, temporal: 1, train: 0.05, pool: true}
  - {name: batch,          kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting,     kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: ideal,          kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/reconcile_noise, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
