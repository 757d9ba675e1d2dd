import numpy as np
import pytest

from hier_intent.inference.estimation import SlotPool


def test_slot_pool_assigns_reuses_and_grows():
    sizes = []
    pool = SlotPool(lambda old, new: sizes.append((old, new)), capacity=2)
    slots, fresh = pool.assign(["a", "b"])
    assert sorted(slots.tolist()) == [0, 1] and sorted(fresh.tolist()) == [0, 1]
    again, fresh2 = pool.assign(["a", "b"])
    assert again.tolist() == slots.tolist() and fresh2.size == 0
    s3, f3 = pool.assign(["a", "c"])  # full: capacity doubles
    assert sizes == [(0, 2), (2, 4)] and s3[0] == slots[0] and f3.tolist() == [s3[1]]
    freed = pool.release(["b"])
    assert freed.tolist() == [slots[1]] and "b" not in pool.slot and pool.ids[slots[1]] is None
    s4, f4 = pool.assign(["d"])
    assert f4.size == 1 and s4[0] in set(range(4)) - {s3[0], s3[1]}
    with pytest.raises(KeyError):
        pool.release(["nobody"])
    assert np.unique([pool.slot[k] for k in pool.slot]).size == len(pool.slot)
