# Beyond the paper: every predictor at the paper's 7 m/s wind jump (5 -> 12 m/s at 2.5 s).
# The tracking metrics (settling time after the jump, regret) are in the dataset and summary;
# the pooled shift-invariant forgetting LMMSE is expected to settle within 50 ms where the
# per-point forgetting RLS needs 0.5-1 s (paper Sect. 5).
name: jump
description: All predictors at a 7 m/s wind jump, with settling times and regret
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: jump, v0: 5.0, v1: 12.0, t_jump: 2.5, duration: 4.0}
ensemble: {realisations: 4, seed: 21}
predictors:
  - {name: classical,  kind: classical,   spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 1.0, reset_every: 1.0}
  - {name: recursive,  kind: rls,         spatial: 3, temporal: 5, forgetting: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/jump, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
