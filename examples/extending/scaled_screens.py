"""A screen generator plugin (YAML: ``atmosphere: {backend: "scaled_screens:ScaledScreens",
scale: 2}``): the spectral sum's screens times ``scale``, so D(r, τ) is scale² times the
configured von Kármán one. scale 1 is the built-in spectral sum, bit for bit."""
from mcengine.schema import positive
from mcengine.turbulence import SpectralScreens
from mcengine.turbulence.spectral import spectral_memory


class ScaledScreens(SpectralScreens):
    parameters = {"scale": positive("a positive factor", 1.0,
                                    doc="Factor on every screen's phase.")}
    can_boil = True                  # what the plan asks before a run starts
    can_turn = True
    statistics = "generator"         # not von Kármán's: tables measure it (statistics: auto)

    @staticmethod
    def exact_for(direction, constant):
        return True                  # frozen flow along any path, as the spectral sum

    @staticmethod
    def memory(n, pitch, L0, duration, max_speed, block, resolution, modes_per_octave, boiling):
        """(fixed, per-realisation) bytes: the spectral sum's."""
        return 0, spectral_memory(n, L0, 1, block=block, modes_per_octave=int(modes_per_octave),
                                  boiling=boiling is not None)

    def __init__(self, *args, scale=1.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.scale = float(scale)

    def steps(self, wind_speed, wind_direction=None):
        return self.scale * super().steps(wind_speed, wind_direction)
