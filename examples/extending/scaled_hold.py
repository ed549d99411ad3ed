"""A predictor plugin (YAML: ``kind: "scaled_hold:ScaledHold"``): the zero-order hold scaled by
a gain, ŷ(t + d) = gain · m(t). gain 1 is the built-in ``hold``; gain 0 predicts nothing."""
from mcengine.predictors import Field, Predictor, apply_coefficients


class ScaledHold(Predictor):
    parameters = {"gain": Field("float", 1.0, "a gain in [0, 1]", low=0.0, high=1.0)}
    warmup = "fill"                          # the plan's window rule: its regressor fill
    colour = "tab:cyan"                      # the report's curves

    def __init__(self, name, spatial, temporal, context, gain=1.0):
        super().__init__(name, spatial, temporal, context)
        self.gain = float(gain)
        self.reset_state()

    def reset_state(self):
        self.a = self.gain * self.zoh_coefficients()     # (R·S, n_reg)

    def current_coefficients(self):
        return self.a

    def process(self, w_update, y, w_predict, learn, t0, wind_speed):
        return apply_coefficients(w_predict, self.a)
