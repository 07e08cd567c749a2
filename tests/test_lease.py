"""The control lease as pure logic (the service tests check it over Zenoh)."""

import pytest

from backend.service.lease import ControlLease, LeaseHeldError


def test_lease_first_commander_holds_and_others_are_refused_by_name():
    lease = ControlLease(timeout_s=3.0)
    lease.claim("ana", 10.0)
    lease.claim("ana", 11.0)  # renews
    with pytest.raises(LeaseHeldError, match="held by 'ana'; you \\('bob'\\) can watch"):
        lease.claim("bob", 11.5)
    assert lease.holder == "ana" and lease.heard_s == 11.0


def test_lease_lapses_after_the_timeout_of_silence_only():
    lease = ControlLease(timeout_s=3.0)
    lease.claim("ana", 10.0)
    assert lease.lapse(12.9) is None and lease.holder == "ana"
    lease.claim("ana", 12.9)
    assert lease.lapse(15.8) is None
    assert lease.lapse(16.0) == "ana" and lease.holder is None
    lease.claim("bob", 16.1)
    assert lease.holder == "bob"


def test_lease_release_only_by_its_holder():
    lease = ControlLease(timeout_s=3.0)
    lease.claim("ana", 1.0)
    assert not lease.release("bob") and lease.holder == "ana"
    assert lease.release("ana") and lease.holder is None
    assert not lease.release("ana")


def test_lease_a_new_holder_starts_its_own_clock():
    lease = ControlLease(timeout_s=1.0)
    lease.claim("ana", 100.0)
    lease.release("ana")
    lease.claim("bob", 50.0)  # an earlier arrival time from another operator's queue
    assert lease.heard_s == 50.0 and lease.lapse(51.5) == "bob"
