"""The bus's sessions as Zenoh opens them: two real sessions over a TCP link."""

import json
import threading
import time

from procs import free_port

from tetherlab.bus.session import declare_publisher, open_session

STATUS_BYTES = 5_800  # the size of a world's status at N = 16


def test_a_large_payload_travels_by_the_link_not_by_shared_memory():
    """Zenoh copies a payload over 3 kB into shared memory for a peer on the same machine,
    and its first few such puts cost the publishing thread 7-10 ms of CPU (docs/bus.md).
    Our sessions turn it off: every sample of a status-sized payload comes by the link (the
    old configuration gave shared memory from the second sample on)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got, done = [], threading.Event()

    def on_sample(sample):
        got.append(sample.payload.as_shm() is not None)
        if len(got) == 10:
            done.set()

    with open_session(endpoint, listen=True) as hub, open_session(endpoint, listen=False) as peer:
        sub = peer.declare_subscriber("tetherlab/test/status", on_sample)
        pub = declare_publisher(hub, "tetherlab/test/status")
        limit = time.monotonic() + 30
        while not pub.matching_status.matching:
            assert time.monotonic() < limit, "the subscriber was never matched"
            time.sleep(0.01)
        for _ in range(10):
            pub.put(b"x" * STATUS_BYTES)
            done.wait(0.05)  # spaced out: Zenoh sets its pool up lazily, after the first
        assert done.wait(30), f"{len(got)} of 10 samples arrived"
        sub.undeclare()
        pub.undeclare()
    assert got == [False] * 10


def test_the_sessions_config_as_zenoh_reads_it_back_open_and_secured(tmp_path):
    from tetherlab.bus.certs import make_certs
    from tetherlab.bus.session import Security, session_config

    conf = session_config(f"tcp/127.0.0.1:{free_port()}", listen=True)
    assert conf.get_json("transport/shared_memory/enabled") == "false"
    make_certs(tmp_path, ["world"])
    secured = session_config(
        f"tls/127.0.0.1:{free_port()}", listen=True, security=Security(tmp_path, "world", 3)
    )
    # both parts of the transport's section: the shared memory off, the link's TLS
    assert secured.get_json("transport/shared_memory/enabled") == "false"
    assert json.loads(secured.get_json("transport/link/tls/root_ca_certificate")) == str(
        tmp_path / "ca.pem"
    )
    assert secured.get_json("transport/link/tls/enable_mtls") == "true"
