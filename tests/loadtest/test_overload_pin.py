"""``loadtest overload --pin``: the server under test gets a core of its own, the load the rest."""

import os

import pytest

from loadtest.overload import split_cores


def test_the_server_core_and_the_load_cores_split_the_usable_ones():
    assert split_cores(False) == (None, None)
    usable = os.sched_getaffinity(0)
    if len(usable) < 2:
        pytest.skip("one usable core: nothing to split")
    server, load = split_cores(True)
    assert len(server) == 1 and server.isdisjoint(load) and server | load == usable


def test_one_core_cannot_be_split(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    with pytest.raises(ValueError, match="needs two usable cores"):
        split_cores(True)
