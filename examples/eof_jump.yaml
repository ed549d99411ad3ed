# The EOF and minimal plugins at the paper's 7 m/s wind jump (5 -> 12 m/s at 2.5 s), beside the
# predictors of experiments/beyond/jump.yaml, on 16 x 16 points (not 74 x 74), 2 realisations.
# 86 s on one thread of the shared 2-core machine:
#   mcengine run examples/eof_jump.yaml --set runtime.threads=1
name: eof_jump
description: EOF and minimal plugins at a 7 m/s wind jump, 16 x 16 points
system:   {n: 16, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: jump, v0: 5.0, v1: 12.0, t_jump: 2.5, duration: 4.0}
ensemble: {realisations: 2, seed: 21}
predictors:
  - {name: classical,  kind: classical,   spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 1.0, reset_every: 1.0}
  - {name: recursive,  kind: rls,         spatial: 3, temporal: 5, forgetting: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: pooled,     kind: pooled,      spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: scheduled,  kind: scheduled,   spatial: 3, temporal: 5, forgetting: 0.95}
  - {name: eof,        kind: "eof_predictor:EOFPredictor", spatial: 3, temporal: 5, history: 1.0, retrain: 0.25, ridge: 1.0e-3}
  - {name: eof_short,  kind: "eof_predictor:EOFPredictor", spatial: 3, temporal: 5, history: 0.25, retrain: 0.05, ridge: 1.0e-3}
  - {name: fls,        kind: "minimal_predictor:ForgettingLS", spatial: 3, temporal: 5, forgetting: 0.999, every: 20}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/eof_jump, figures: true}
runtime:  {device: cpu, dtype: float64, threads: 2, distributed: null}
