import numpy as np
import pytest

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SampleBlock, VehicleRead


def test_block_rejects_rows_that_do_not_match_channel_names():
    with pytest.raises(RecordError, match=r"block.data: has 2 rows for 3 channel names"):
        SampleBlock(stamp_ns=0, rate_hz=1000.0, channels=("a", "b", "c"), data=np.zeros((2, 5)))


def test_block_end_is_next_block_stamp():
    b = SampleBlock(stamp_ns=10, rate_hz=1000.0, channels=("a",), data=np.zeros((1, 100)))
    assert b.end_ns == 10 + 100_000_000


@pytest.mark.parametrize("offsets", [(float("nan"),), (0.0, float("inf")), (float("nan"), 2.0)])
def test_an_rfid_read_with_non_finite_axle_offsets_is_rejected(offsets):
    with pytest.raises(RecordError, match=r"axle_offsets_m"):
        VehicleRead(stamp_ns=0, vehicle_id="v", vehicle_type="Shimmns", position=0,
                    length_m=12.0, axle_offsets_m=offsets, speed_mps=20.0)
