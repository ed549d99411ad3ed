# A one-minute tour (2 CPU cores): one synthetic night, the paper's predictors on a 32 x 32
# sub-grid, 2 s, 3 realisations. Writes outputs/quickstart/{quickstart.nc, rms_time.png,
# coefficients.png, summary.md}. One torch thread keeps the tour's numbers as they were
# (threads change them by rounding); --set runtime.threads=auto takes the cores left free.
name: quickstart
description: Varying wind (synthetic 2007-06-15 night), classical vs forgetting vs ideal s3t5
system:   {n: 32, pitch: 0.5, aperture: square, sampling: point, wavelength: 2.2e-6, loop_rate: 1000.0, delay: 2, noise_ratio: 0.02, noise_reference: point}
atmosphere: {r0: 0.13, r0_wavelength: 5.0e-7, L0: 24.0, wind_direction: 0.0, backend: torch}
wind:     {model: night, night: 2007-06-15, section: 2.0}
ensemble: {realisations: 3, seed: 1}
predictors:
  - {name: classical,  kind: classical,   spatial: 1, temporal: 1, train: 0.05}
  - {name: batch,      kind: reset_batch, spatial: 3, temporal: 5, train: 0.5, reset_every: 0.5}
  - {name: forgetting, kind: rls,         spatial: 3, temporal: 5, forgetting: 0.999}
  - {name: ideal,      kind: ideal,       spatial: 3, temporal: 5, speed_step: 0.25}
outputs:  {dir: outputs/quickstart, figures: true, probes: [[16, 16]], snapshots: [1.0, 1.99]}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null}
