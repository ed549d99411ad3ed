"""Small stand-ins for the physics subsystems, for the engine/ensemble tests.

They are deterministic per realisation key (so chunking and workers must not matter) and
cheap. Module-level classes so dask workers can unpickle them.
"""
import numpy as np
import torch

from mcengine.engine import Components
from mcengine.plan import build_plan
from mcengine.seeding import torch_generator


class FakeGrid:
    def __init__(self, n, aperture="square"):
        self.n = n
        yy, xx = np.mgrid[:n, :n] - (n - 1) / 2
        self.mask = np.ones((n, n), bool) if aperture == "square" else np.hypot(xx, yy) <= n / 2
        self.valid_count = int(self.mask.sum())


class FakeScreens:
    """AR(1) in time, white in space, one generator per realisation."""

    def __init__(self, keys, n, dtype):
        self.gens = [torch_generator(*k, stream="screen") for k in keys]
        self.n, self.dtype = n, dtype
        self.state = torch.stack([torch.randn(n, n, generator=g, dtype=dtype) for g in self.gens])

    def steps(self, v):
        out = []
        for i in range(v.shape[1]):
            eps = torch.stack([torch.randn(self.n, self.n, generator=g, dtype=self.dtype)
                               for g in self.gens])
            a = torch.exp(-v[:, i] * 1e-3)[:, None, None].to(self.dtype)
            self.state = a * self.state + torch.sqrt(1 - a ** 2) * eps
            out.append(self.state)
        return torch.stack(out, dim=1)


class FakeNoise:
    def __init__(self, keys, n, rms, dtype):
        self.gens = [torch_generator(*k, stream="noise") for k in keys]
        self.n, self.rms, self.dtype = n, rms, dtype

    def sample(self, k):
        # One draw per frame, so the numbers do not depend on the block size.
        return self.rms * torch.stack([torch.stack([torch.randn(self.n, self.n, generator=g,
                                                                dtype=self.dtype)
                                                    for _ in range(k)]) for g in self.gens])


class FakeHold:
    """ŷ(t+d) = g · m(t): a zero-order hold with a gain."""

    def __init__(self, gain, R, n, n_reg):
        self.gain, self.R, self.n, self.n_reg = gain, R, n, n_reg
        self.k = 0

    def step_block(self, M, wind_speed):
        self.k = M.shape[1]
        self.count = getattr(self, "count", 0) + self.k
        return self.gain * M

    @property
    def coefficients(self):
        c = torch.zeros(self.R, self.n * self.n, self.n_reg, dtype=torch.float64)
        c[..., 0] = self.gain + 1e-6 * self.count
        return c

    def extra_outputs(self):
        return {"gain": torch.full((self.R, self.k), float(self.gain))}


class FakeComponents(Components):
    """Every subsystem replaced; optionally raise after `fail_after` chunks (resume tests)."""

    def grid(self, case):
        return FakeGrid(case.config.system.n, case.config.system.aperture)

    def r0(self, case):
        return 0.769

    def wind(self, case, T, keys, dtype):
        base = torch.tensor([5.0 + (k[2] % 3) + 0.5 * k[1] for k in keys], dtype=dtype)
        ramp = torch.linspace(0, 1, T, dtype=dtype)
        return base[:, None] + ramp[None, :]

    def screens(self, case, grid, r0, keys, T, max_speed, dtype, device):
        return FakeScreens(keys, case.config.system.n, dtype)

    def noise(self, case, sigma, keys, dtype, device):
        return FakeNoise(keys, case.config.system.n, sigma, dtype)

    def statistics(self, case, grid, r0):
        return None

    def predictors(self, case, grid, r0, sigma, R, dtype, device, statistics=None, keys=None):
        gains = {"ideal": 0.95, "classical": 1.0, "batch": 0.9, "rls": 0.97, "reset_batch": 0.9}
        return [FakeHold(gains.get(p.kind, 0.8), R, case.config.system.n,
                         p.spatial ** 2 * p.temporal) for p in case.predictors]


class DyingComponents(FakeComponents):
    """The process running a chunk dies (a dask worker lost, e.g. to the OOM killer)."""

    def grid(self, case):
        import os
        os._exit(1)


def case_plan(cfg, index=0):
    """The run plan's case ``index`` of a validated experiment (what ``run_chunk`` takes)."""
    return build_plan(cfg).cases[index]
