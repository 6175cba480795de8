"""`wim-sim plot`: the default cell of a two-rail run, --channel for share.png, and the
moving-load shares against the static solve."""

import numpy as np
import pytest

from wim_model.track import build_track, track_preset
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SensorDynamics
from wim_sim import plot
from wim_sim.io import read_run
from wim_sim.run import run_scenario
from wim_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def two_rail(tmp_path_factory):
    from wim_sim.io import write_run

    out = tmp_path_factory.mktemp("two-rail")
    scenario = load_scenario("paper-8", {"model": "a", "sensors.layout": "two-rail"})
    write_run(run_scenario(scenario), out)
    return read_run(out)


def test_default_cell_is_the_middle_of_the_first_rail(two_rail):
    left = sorted((c for c in two_rail.site.channels if c.rail == "left"), key=lambda c: c.x_m)
    assert len(left) == 10 and len(two_rail.site.channels) == 20
    assert plot.default_channel(two_rail) == left[4].name  # (10 - 1) // 2, not the end cell


def test_share_follows_the_channel(two_rail, tmp_path, monkeypatch):
    seen = []
    real = plot.moving_forces

    def spy(track, v, x_m, n, sensor=None):
        seen.append(x_m)
        return real(track, v, x_m, n, sensor)

    monkeypatch.setattr(plot, "moving_forces", spy)
    target = next(c for c in two_rail.site.channels if c.name == "lc_r_02")
    plot.plot_run(two_rail, tmp_path / "s.png", "share", "lc_r_02")
    assert seen and set(seen) == {target.x_m}
    with pytest.raises(RecordError, match="lc_l_00"):
        plot.plot_run(two_rail, tmp_path / "s.png", "share", "nope")


def test_moving_shares_against_the_static_solve():
    track = build_track(track_preset("paper"))
    x = 2.4
    static = plot.static_share(track, x, 10)
    slow = plot.moving_share(track, 5.0, x, 10)
    assert np.abs(slow - static).max() < 0.005  # quasi-static track at 5 m/s
    cell = SensorDynamics(bandwidth_hz=20.0, zeta=0.7)
    _, f5 = plot.moving_forces(track, 5.0, x, 10, cell)
    near40, f40 = plot.moving_forces(track, 40.0, x, 10, cell)
    # the cells lag the load: at 40 m/s the sleeper behind it reads more than the one ahead
    behind, ahead = np.argmin(np.abs(near40 - (x - 0.6))), np.argmin(np.abs(near40 - (x + 0.6)))
    assert f40[behind] > f40[ahead] + 0.05
    assert f5[0] > f40[0] + 0.05  # the nearest cell reads less the faster the load
