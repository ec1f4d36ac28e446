"""hydrocascade: a MuJoCo physics-in-the-loop testbed for hydraulically driven manipulators."""

__version__ = "0.1.0"
