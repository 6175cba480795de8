"""The seed's 10-sleeper zone at 1 kHz with its 20 Hz load cells (G(s), zeta 0.7): what the
dynamic and rail-profile tests build their signals on (the ``basis`` fixture of
tests/conftest.py is tabulated for it)."""

RATE = 1000.0
CH = tuple(0.6 * k for k in range(10))
