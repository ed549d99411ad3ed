# Paper Fig. 3: the ARTFIMA wind-speed model. Runs the wind through the engine at the model's
# own 20 Hz for 30 minutes (a tiny 8 x 8 grid on a coarse screen lattice: the phase is not the
# point here) and plots the simulated PSD (Welch) beside the model's (outputs.wind_psd).
name: wind_psd
description: ARTFIMA wind-speed PSD, simulated vs model (paper Fig. 3)
system:   {n: 8, pitch: 0.5, loop_rate: 20.0, delay: 2, noise_ratio: 0.02}
atmosphere: {r0: 0.13, L0: 24.0, resolution: 0.5}
wind:     {model: artfima, mean: 10.0, std: 2.0, d: 0.91, lam: 0.016, phi: [0.999], theta: [1.0047], fs: 20.0, duration: 1800.0}
ensemble: {realisations: 6, seed: 3}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 5.0}
outputs:  {dir: outputs/wind_psd, figures: true, wind_psd: true}
runtime:  {device: cpu, dtype: float64, threads: auto, distributed: null, block: 2000}
