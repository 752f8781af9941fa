"""CAV slots: first in, first out; extra CAVs drive as humans; a slot is kept until the CAV leaves."""

from __future__ import annotations

from mixedautonomy_env.slots import SlotTable


def test_fifo_slots():
    t = SlotTable(2)
    assert t.update(("a",)) == ["a", None]
    assert t.update(("a", "b", "c")) == ["a", "b"]  # c waits, drives as a human
    assert t.update(("b", "c", "d")) == ["c", "b"]  # a left: its slot goes to the earliest waiting CAV
    assert t.update(("d",)) == ["d", None]
    t.reset()
    assert t.slots == [None, None]


def test_merge_slots_follow_departure_order(make_env):
    env = make_env("merge_2", horizon=200)
    env.reset(seed=0)
    seen = []
    while env.agents:
        env.step({})
        slots = env.slots
        cavs = env.snapshot.cav_ids
        assert all(v in cavs for v in slots if v is not None)
        held = [v for v in slots if v is not None]
        assert len(held) == min(len(cavs), 17)
        for v in held:
            if v not in seen:
                seen.append(v)
    numbers = [int(v.split(".")[1]) for v in seen if v.startswith("cav_main.")]
    assert numbers == sorted(numbers), "slots go to CAVs in the order they entered"
