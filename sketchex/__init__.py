"""sketchex: sketched example shapes for example-based elastic simulation."""

__version__ = "0.1.0"
