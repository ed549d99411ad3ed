"""A wind-direction model plugin (YAML: ``wind: {direction_model: "veer:Veer", ...}``): the
wind veers at a constant rate, θ(t) = θ0 + rate · t."""
import numpy as np

from mcengine.schema import Field
from mcengine.wind import DirectionModel


class Veer(DirectionModel):
    parameters = {
        "veer_rate": Field("float", 10.0, "a rate in degrees per second", unit="deg/s"),
    }

    @classmethod
    def constant(cls, wind):
        return wind.veer_rate == 0.0

    @classmethod
    def series(cls, wind, theta0, times, keys):
        if wind.veer_rate == 0.0:
            return None                     # screens keep their constant direction
        return np.broadcast_to(theta0 + wind.veer_rate * times, (len(keys), len(times)))

    @classmethod
    def describe(cls, wind, theta0):
        return f"veering from {theta0:g} deg at {wind.veer_rate:g} deg/s"
