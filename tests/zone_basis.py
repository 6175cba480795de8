"""The seed's 10-sleeper zone at 1 kHz with its 20 Hz load cells (G(s), zeta 0.7): what the
dynamic and rail-profile tests build their signals on, and its basis (`tabulated`)."""

from collections.abc import Iterator

import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.basis import Basis, BasisConfig, get_basis
from wim_model.track import track_preset
from wim_msgs_py.records import SensorDynamics

RATE = 1000.0
CH = tuple(0.6 * k for k in range(10))


def tabulated(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Basis]:
    """The zone's basis at 15-25 m/s, computed in a cache of its own (a module fixture's
    body: ``yield from tabulated(tmp_path_factory)``)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("WIM_CACHE_DIR", str(tmp_path_factory.mktemp("basis")))
    mp.setattr(basis_mod, "_MEMO", {})
    yield get_basis(BasisConfig(track_preset("paper"), CH, RATE, SensorDynamics(20.0, 0.7),
                                speeds_mps=(15.0, 20.0, 25.0)))
    mp.undo()
