"""hybrid_arm.testing itself: the Watcher on a real router (values, history, a timeout that
names what was awaited and what was seen), free ports, and a service's token awaited."""

from __future__ import annotations

import socket

import pytest

from common.keys import Keys
from common.messages import JointCommand, pack
from hybrid_arm.testing import Topic, Watcher, free_port, start_module, stop_process, wait_alive


def test_free_port_is_bindable():
    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def test_watcher_keeps_latest_counts_and_history(client):
    key, other = "harness/a", "harness/b"
    with Watcher(client, Topic(key, keep=None), (other, JointCommand.from_bytes)) as w:
        pub = client.declare_publisher(key)
        try:
            # A subscription may reach the router after the first puts: put until one is heard.
            w.wait(
                lambda w: pub.put(pack({"n": 0})) or w.count(key) > 0,
                10,
                "the subscription in place",
            )
            for n in range(1, 4):
                pub.put(pack({"n": n}))
            assert w.wait(lambda w: w.latest(key) == {"n": 3}, 10, "n = 3")
        finally:
            pub.undeclare()
        assert [v["n"] for v in w.history(key)][-3:] == [1, 2, 3]
        assert w.latest(other) is None and w.count(other) == 0
        w.clear([key])
        assert w.latest(key) is None and w.history(key) == []
        with pytest.raises(
            AssertionError, match=r"waiting for the impossible; last: .*harness/a"
        ) as err:
            w.clear([other])
            w._latest[key] = {"n": 3}  # what a timeout shows: the last value per key
            w.wait(lambda w: False, 0.05, "the impossible")
        assert "'n': 3" in str(err.value)


def test_a_timeout_before_any_value_says_nothing_came(client):
    with (
        Watcher(client, "harness/never") as w,
        pytest.raises(AssertionError, match="nothing received on harness/never"),
    ):
        w.wait(lambda w: w.latest("harness/never"), 0.05, "a value")


def test_wait_alive_sees_a_service_and_stop_process_ends_it(router, client, tmp_path):
    keys = Keys("harness/arm")
    proc = start_module(
        "services.kinematics", router, "--root", keys.root, log_path=tmp_path / "k.log"
    )
    try:
        wait_alive(client, keys.alive("kinematics"), proc=proc)
    finally:
        stop_process(proc)
    assert proc.poll() is not None
