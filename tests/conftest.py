"""Fixtures shared by the test modules of this directory."""

import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.basis import BasisConfig, get_basis
from wim_model.track import track_preset
from wim_msgs_py.records import SensorDynamics
from zone_basis import CH, RATE


@pytest.fixture(scope="module")
def basis(tmp_path_factory):
    """The basis of `zone_basis`'s zone tabulated at 15-25 m/s, in a cache of the module's
    own (a module that defines its own ``basis`` uses that one)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("WIM_CACHE_DIR", str(tmp_path_factory.mktemp("basis")))
    mp.setattr(basis_mod, "_MEMO", {})
    yield get_basis(BasisConfig(track_preset("paper"), CH, RATE, SensorDynamics(20.0, 0.7),
                                speeds_mps=(15.0, 20.0, 25.0)))
    mp.undo()
