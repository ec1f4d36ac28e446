"""hydrocascade: a MuJoCo physics-in-the-loop testbed for hydraulically driven manipulators."""

#: the version of pyproject.toml (tests/test_messages.py checks that the two agree); a
#: constant, since looking the distribution up costs every command 30-100 ms
__version__ = "0.1.0"
