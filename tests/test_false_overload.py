"""The false-overload measure of `wim-bench accuracy` on one site of the seed benchmark:
the real alarm logic (uncertainty_k 4) on the benchmark train, every axle under the
limit, raises no ERROR, because the error an axle would need is far above its error."""

from wim_estimator.alarms import AlarmLimits
from wim_estimator.bench import accuracy as acc


def test_a_conforming_train_raises_no_false_overload_error():
    n, errors, needed_pct, worst_pct = acc.run_false_overload(1)
    assert (n, errors) == (8, 0)
    # the 22 t axles need 22.5 t + 4 std: over 2 % more than they weigh
    assert needed_pct > 100 * (22.5 / 22.0 - 1) and needed_pct > 2 * worst_pct
    assert AlarmLimits().uncertainty_k == 4
