"""legfg.types: validation of frame streams gives typed errors naming frame and field."""

import numpy as np
import pytest

from legfg import Dataset, Frame, FrameTable, InvalidDataError


def table(**over):
    t = over.pop("t", np.array([0.1, 0.2, 0.3, 0.4]))
    kind = over.pop("kind", ["sample", "liftoff", "sample", "touchdown"])
    ch = {"theta": over.pop("theta", np.array([0.1, 0.2, 0.3, 0.4]))}
    return FrameTable(t, kind, ch, **over)


def test_frames_materialise_lazily_and_round_trip():
    ft = table()
    f = ft[1]
    assert isinstance(f, Frame) and f.kind == "liftoff" and f.index == 1
    assert f.data["theta"] == pytest.approx(0.2)
    again = FrameTable.from_frames(list(ft))
    np.testing.assert_array_equal(again.t, ft.t)
    assert again.kinds() == ft.kinds()


@pytest.mark.parametrize(
    "over,index,field",
    [
        ({"theta": np.array([0.1, np.nan, 0.3, 0.4])}, 1, "theta"),
        ({"t": np.array([0.1, 0.3, 0.2, 0.4])}, 2, "t"),
        ({"t": np.array([0.1, 0.2, 0.2, 0.4])}, 2, "t"),
        ({"t": np.array([0.1, np.inf, 0.3, 0.4])}, 1, "t"),
        ({"kind": ["sample", "liftof", "sample", "touchdown"]}, 1, "kind"),
    ],
)
def test_invalid_streams(over, index, field):
    with pytest.raises(InvalidDataError) as e:
        table(**over)
    assert (e.value.index, e.value.field) == (index, field)
    assert f"frame {index}" in str(e.value)


def test_wrong_channel_shape():
    with pytest.raises(InvalidDataError) as e:
        FrameTable([0.1, 0.2], ["sample"] * 2, {"theta": np.zeros(3)})
    assert e.value.field == "theta"


def test_masked_values_are_not_checked():
    ft = FrameTable([0.1, 0.2], ["sample"] * 2, {"rho": np.array([np.nan, 1.0])},
                    present={"rho": np.array([False, True])})
    assert "rho" not in ft[0].data


def test_event_order():
    with pytest.raises(InvalidDataError) as e:
        Dataset(table(kind=["sample", "touchdown", "sample", "touchdown"]))
    assert e.value.index == 3 and "touchdown" in str(e.value)
    with pytest.raises(InvalidDataError) as e:
        Dataset(table(), meta={"initial_phase": "flight"})
    assert e.value.index == 1 and "liftoff without a preceding touchdown" in str(e.value)
    Dataset(table(), meta={"initial_phase": "stance"})  # valid


def test_non_numeric_values():
    with pytest.raises(InvalidDataError) as e:
        FrameTable([0.1, 0.2], ["sample"] * 2, {"theta": np.array(["a", "b"])})
    assert e.value.field == "theta"
    with pytest.raises(InvalidDataError) as e:
        FrameTable(["x", "y"], ["sample"] * 2, {})
    assert e.value.field == "t"
