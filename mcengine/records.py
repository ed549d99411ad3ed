"""The per-frame records of a run, declared once: what the engine keeps per realisation and
frame, how the chunk names it, what the dataset calls it, its shape and units, and so how
many values per frame the plan's memory model sizes.

A leaf (it imports nothing of mcengine). :mod:`mcengine.engine` writes the chunk arrays under
:meth:`FrameRecord.key`, :mod:`mcengine.results` reads them back by the same keys and names
the dataset variables by :meth:`FrameRecord.variable`, and :mod:`mcengine.plan` counts
:func:`values_per_frame` from the same declarations, so a new record cannot be written by one
and missed by another.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FrameRecord", "RESIDUAL_RMS", "WIND_SPEED", "LAYER_WIND_SPEED",
           "LAYER_WIND_DIRECTION", "PROBE_PHASE", "PROBE_MEASUREMENT", "PREDICTOR_EXTRA",
           "COEFFICIENTS", "FRAME_RECORDS", "values_per_frame", "PROBE_HALF", "PROBE_SIDE"]

#: Probes record the (2·PROBE_HALF+1)² neighbourhood around each probe point.
PROBE_HALF = 1
#: m, the side of that neighbourhood
PROBE_SIDE = 2 * PROBE_HALF + 1


@dataclass(frozen=True)
class FrameRecord:
    """One record a chunk returns.

    Parameters
    ----------
    name : str
        The chunk key (and dataset variable) of a single record; for a family of records
        (one per predictor output or per predictor), the prefix of ``name:<member>``.
    dims : tuple of str
        The chunk array's dimensions (``realisation`` is the chunk's r, ``time`` is T).
    units : str
        CF units of the values.
    long_name : str
        The dataset variable's long name (``{member}`` for a family's member).
    per_member : bool
        Whether the record is a family keyed ``name:<member>``.
    variable_prefix : str
        The dataset variable of a member: ``variable_prefix + member``.
    dtype : str
        The values' type in the chunk (the memory model's 8 bytes per value).
    """

    name: str
    dims: tuple
    units: str
    long_name: str = ""
    per_member: bool = False
    variable_prefix: str = ""
    dtype: str = "float64"

    def key(self, member: str | None = None) -> str:
        """The chunk key: ``name``, or ``name:<member>`` for a family."""
        return f"{self.name}:{member}" if self.per_member else self.name

    def member(self, key: str) -> str | None:
        """The member a chunk key names, or None when the key is not this family's."""
        prefix = f"{self.name}:"
        return key[len(prefix):] if self.per_member and key.startswith(prefix) else None

    def variable(self, member: str | None = None) -> str:
        """The dataset variable of the record (of a family's member)."""
        return f"{self.variable_prefix}{member}" if self.per_member else self.name

    def values(self, sizes: dict) -> int:
        """Values per realisation and frame, given the sizes of its other dimensions."""
        out = 1
        for d in self.dims:
            if d not in ("realisation", "time"):
                out *= int(sizes[d])
        return out


RESIDUAL_RMS = FrameRecord("residual_rms", ("predictor", "realisation", "time"), "rad",
                           "residual RMS")
WIND_SPEED = FrameRecord("wind_speed", ("realisation", "time"), "m s-1", "wind speed")
LAYER_WIND_SPEED = FrameRecord("layer_wind_speed", ("realisation", "layer", "time"), "m s-1",
                               "wind speed of each layer")
LAYER_WIND_DIRECTION = FrameRecord("layer_wind_direction", ("realisation", "layer", "time"),
                                   "degree", "wind direction of each layer")
PROBE_PHASE = FrameRecord("probe_phase", ("realisation", "time", "probe", "m", "m"), "rad",
                          "true phase around each probe")
PROBE_MEASUREMENT = FrameRecord("probe_measurement", ("realisation", "time", "probe", "m", "m"),
                                "rad", "measurement around each probe")
FRIED_PARAMETER = FrameRecord("fried_parameter", ("realisation", "time"), "m",
                              "Fried parameter r0(t) at r0_wavelength (atmosphere.r0_model; "
                              "atmosphere.r0 is its median)")
#: a predictor's per-frame outputs (``extra_outputs``): one (P, r, T) array per output name,
#: NaN for the predictors without it
PREDICTOR_EXTRA = FrameRecord("extra", ("predictor", "realisation", "time"), "1",
                              "predictor output '{member}'", per_member=True,
                              variable_prefix="extra_")
#: coefficient snapshots, one per predictor (not per frame: at the snapshot frames only)
COEFFICIENTS = FrameRecord("coefficients", ("snapshot", "point", "realisation", "n_reg"), "1",
                           "prediction coefficients of '{member}'", per_member=True,
                           variable_prefix="coefficients_")

#: the records kept for every frame, in the order the memory model adds them
FRAME_RECORDS = (RESIDUAL_RMS, PREDICTOR_EXTRA, WIND_SPEED, LAYER_WIND_SPEED,
                 LAYER_WIND_DIRECTION, FRIED_PARAMETER, PROBE_PHASE, PROBE_MEASUREMENT)


def values_per_frame(predictors: int, extras: int, layers: int, probes: int,
                     probe_side: int, seeing: bool = False) -> int:
    """float64 values a chunk keeps per realisation and frame (:data:`FRAME_RECORDS`).

    Parameters
    ----------
    predictors : int
        P.
    extras : int
        Distinct per-frame predictor outputs (each a (P, r, T) record).
    layers : int
        L, 0 for a single-layer run (no layer records).
    probes : int
        Probes, 0 for none.
    probe_side : int
        m, the side of a probe's neighbourhood.
    seeing : bool
        Whether r0 changes (``atmosphere.r0_model``): r0(t) is kept.
    """
    sizes = {"predictor": predictors, "layer": layers, "probe": probes, "m": probe_side}
    counts = {PREDICTOR_EXTRA: extras, LAYER_WIND_SPEED: int(layers > 0),
              LAYER_WIND_DIRECTION: int(layers > 0), FRIED_PARAMETER: int(seeing),
              PROBE_PHASE: int(probes > 0),
              PROBE_MEASUREMENT: int(probes > 0)}
    return sum(r.values(sizes) * counts.get(r, 1) for r in FRAME_RECORDS)
