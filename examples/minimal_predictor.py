"""The smallest useful plugin (YAML: ``kind: "minimal_predictor:ForgettingLS"``): the forgetting
LMMSE as exponentially weighted least squares, solved every ``every`` frames, one per point."""
import torch
from mcengine.predictors import Field, Predictor


class ForgettingLS(Predictor):
    parameters = {"forgetting": Field("float", 0.999, "a factor in (0, 1]", low=0.0,
                                      high=1.0, low_open=True),
                  "every": Field("int", 10, "a positive number of frames", low=1)}

    def __init__(self, name, spatial, temporal, context, forgetting=0.999, every=10):
        super().__init__(name, spatial, temporal, context)
        self.lam, self.every = float(forgetting), int(every)
        self.reset_state()

    def reset_state(self):
        self.a = self.zoh_coefficients()                       # (B, n_reg), B = R·S filters
        self.C = self.a.new_zeros(self.a.shape + self.a.shape[-1:])   # Σ λ^age w wᵀ
        self.c = torch.zeros_like(self.a)                      # Σ λ^age w m

    def current_coefficients(self):
        return self.a

    def boundaries(self, t0, t1):                              # no chunk spans a solve frame
        return range((t0 // self.every + 1) * self.every, t1, self.every)

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        yhat = (w_predict * self.a[:, None]).sum(-1)           # (B, k): the model so far
        if learn:                                              # the pairs (w(t − d), m(t))
            k = y.shape[1]
            age = torch.arange(k - 1, -1, -1, dtype=y.dtype, device=y.device)
            wl = w_update * self.lam ** age[:, None]
            self.C = self.lam ** k * self.C + wl.mT @ w_update
            self.c = self.lam ** k * self.c + (wl.mT @ y[..., None])[..., 0]
            if (t0 + k) % self.every == 0:                     # used from the next frame on
                d = self.C.diagonal(dim1=1, dim2=2)            # tiny ridge: empty taps get 0
                ridge = torch.diag_embed((1e-9 * d.mean(-1, True) + 1e-30).expand_as(d))
                self.a = torch.linalg.solve(self.C + ridge, self.c)
        return yhat
