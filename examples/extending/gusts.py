"""A wind-speed model plugin (YAML: ``wind: {model: "gusts:Gusts", ...}``): periodic gusts,
v(t) = |mean + amplitude · sin(2π t / period)|, the same for every realisation (reflected
at 0 like the built-in models: a speed is a magnitude)."""
import math

import torch

from mcengine.schema import nonnegative, positive
from mcengine.wind import WindModel


class Gusts(WindModel):
    parameters = {
        # new keys of the wind section; 'mean' is the artfima model's key, declared alike
        "mean": nonnegative("a non-negative mean speed in m/s", 10.0, sweep=True, unit="m/s",
                            doc="Mean speed of the artfima model."),
        "amplitude": nonnegative("a non-negative gust amplitude in m/s", 2.0, unit="m/s"),
        # a time within the run: --smoke scales it with the run
        "period": positive("a positive gust period in seconds", 1.0, unit="s", time_like=True),
    }

    @classmethod
    def series(cls, wind, times, keys, dtype, device):
        t = torch.as_tensor(times, dtype=dtype, device=device)
        v = (wind.mean + wind.amplitude * torch.sin(2 * math.pi * t / wind.period)).abs()
        return v.expand(len(keys), -1).clone()

    @classmethod
    def max_speed(cls, wind, loop_rate, n_frames, keys):
        return float(wind.mean + wind.amplitude)    # sizes the speed table without a draw

    @classmethod
    def describe(cls, wind):
        return f"gusts {wind.mean:g} +- {wind.amplitude:g} m/s every {wind.period:g} s"
