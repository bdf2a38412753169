"""The GC pacer: no automatic collection while active, the default generational policy run by
hand at the loop's chosen points, the collector restored afterwards (also when nested)."""

from __future__ import annotations

import gc

from sitl_bridge.gc_pacer import GcPacer


class _Node:
    def __init__(self) -> None:
        self.me = self  # a reference cycle: only the cyclic collector frees it


def test_pacer_disables_automatic_collection_and_collects_when_due():
    enabled = gc.isenabled()
    with GcPacer() as pacer:
        assert not gc.isenabled()
        t0 = gc.get_threshold()[0]
        _ = [_Node() for _ in range(3 * t0)]  # well past the gen-0 threshold: nothing ran by itself
        assert gc.get_count()[0] >= 3 * t0
        assert pacer.collect_if_due() == 0  # now, where the loop allows it
        assert gc.get_count()[0] < t0 and pacer.collections[0] == 1 and len(pacer.pause_ms) == 1
        assert pacer.collect_if_due() is None  # nothing due right after a collection
        # after threshold1 gen-0 collections the next one due is a gen-1 one (default policy)
        gens = []
        while 1 not in gens and len(gens) < 100:
            _ = [_Node() for _ in range(t0 + 10)]
            gens.append(pacer.collect_if_due())
        assert gens.count(0) + 1 == gc.get_threshold()[1] and gens[-1] == 1
    assert gc.isenabled() == enabled and gc.get_freeze_count() == 0  # restored as it was


def test_nested_pacers_restore_the_collector_only_at_the_last_stop():
    gc.enable()
    a, b = GcPacer(), GcPacer()
    a.start()
    frozen = gc.get_freeze_count()
    assert frozen > 0  # set-up objects moved out of every future collection
    b.start()
    a.stop()
    assert not gc.isenabled()  # b still running
    b.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_disabled_pacer_changes_nothing():
    gc.enable()
    p = GcPacer(enabled=False)
    p.start()
    assert gc.isenabled() and p.collect_if_due() is None
    p.stop()
    assert gc.isenabled()
