# Paper Fig. 6: s3t5 recursive, forgetting and resetting batch LMMSE at a 7 m/s wind jump.
# The batch trains on 2.5 s and retrains every 2.5 s on the last 2.5 s: the model that comes
# online at 7.5 s has seen only post-jump data (the paper's re-calibration after the jump).
name: adaptive
description: Recursive vs forgetting vs resetting batch s3t5 at a 7 m/s wind jump (paper Fig. 6)
system:   {n: 74, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: jump, v0: 5.0, v1: 12.0, t_jump: 5.0, duration: 10.0}
ensemble: {realisations: 10, seed: 6}
predictors:
  - {name: recursive,  kind: rls,         spatial: 3, temporal: 5, forgetting: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 2.5}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/adaptive, figures: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
