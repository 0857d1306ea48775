"""Slot bookkeeping of the worker: attach, detach, reset and stale messages."""

from worker.slots import SlotTable


def test_attach_reset_detach_and_stale_messages() -> None:
    t = SlotTable(4)
    assert t.apply("attach", 2, "s1", {"user": "ada", "device": "phone"}) == "attach"
    assert t.active == [2] and t.slots[2].user == "ada"
    assert t.apply("reset", 2, "s1", {}) == "reset" and t.slots[2].episode == 1
    assert t.apply("end", 2, "s1", {}) == "end" and t.slots[2].episode == 2
    assert t.apply("discard", 2, "s1", {}) == "discard" and t.slots[2].episode == 3
    assert t.apply("reset", 2, "someone-else", {}) is None  # not theirs
    assert t.apply("detach", 2, "s0", {}) is None
    assert t.apply("detach", 2, "s1", {}) == "detach" and t.active == []
    assert t.apply("attach", 9, "s", {}) is None  # no such slot
    t.apply("attach", 0, "a", {})
    t.apply("attach", 1, "b", {})
    assert t.detach_all() == [0, 1] and t.used == 0
