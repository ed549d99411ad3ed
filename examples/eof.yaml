# The EOF predictor (examples/eof_predictor.py, Guyon & Males 2017) and the minimal plugin
# (examples/minimal_predictor.py) beside the paper's predictors on Table 2's cases, scaled down
# for a laptop: 16 x 16 points (not 74 x 74), 2 realisations, 5 s sections. The plugins are
# named 'module:Class'; the modules are found beside this file. Measured: 61-204 s per case on
# one thread of the shared 2-core machine (busy), about 12 min in all:
#   mcengine run examples/eof.yaml --set runtime.threads=1
name: eof
description: EOF and minimal plugins beside the paper's predictors, Table 2 cases on 16 x 16 points
system:   {n: 16, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: [24.0, 80.0], wind_direction: 0.0, backend: torch}
wind:     {model: night, night: [2007-06-15, 2008-05-09, 2006-11-22], section: 5.0}
ensemble: {realisations: 2, seed: 1}
predictors:
  - {name: classical,  kind: batch,       spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 2.5, reset_every: 1.0}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  # EOF on the paper's s3t5 history, and on a wider s5t3 one (75 taps); 1 s of history, new model every 0.25 s
  - {name: eof,        kind: "eof_predictor:EOFPredictor", spatial: 3, temporal: 5, history: 1.0, retrain: 0.25, ridge: 1.0e-3}
  - {name: eof_wide,   kind: "eof_predictor:EOFPredictor", spatial: 5, temporal: 3, history: 1.0, retrain: 0.25, ridge: 1.0e-3}
  - {name: fls,        kind: "minimal_predictor:ForgettingLS", spatial: 3, temporal: 5, forgetting: 0.999, every: 20}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5}
outputs:  {dir: outputs/eof, figures: true}
runtime:  {device: cpu, dtype: float64, threads: 2, distributed: null}
