"""inspect: post-excavation landscape inspection from an excavator's own sensors."""

__version__ = "0.1.0"
