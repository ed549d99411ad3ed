"""mcengine: Monte-Carlo engine for data-driven wavefront prediction under time-variant turbulence."""
__version__ = "0.1.0"
