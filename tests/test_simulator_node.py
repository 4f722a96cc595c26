"""The simulator node's direct (synchronous) publishing, without a master: a subscriber
that stops reading is dropped after the send timeout instead of blocking the simulation;
one that reads keeps its connection."""
import socket
import threading
import time
from types import SimpleNamespace

from rospy.impl.tcpros_base import TCPROSTransport
from rospy.impl.tcpros_pubsub import TCPROSPub
from rospy.topics import _PublisherImpl
from sensor_msgs.msg import LaserScan

from ndt2d_mapping.nodes.simulator_node import bound_blocking


def publisher_with_subscriber(topic="/laser"):
    """A rospy publisher implementation (queue_size None: writes in the caller's thread)
    with one TCPROS connection over a socket pair; (publisher, transport, the peer's socket)."""
    impl = _PublisherImpl(topic, LaserScan)
    ours, peer = socket.socketpair()
    transport = TCPROSTransport(TCPROSPub(topic, LaserScan), topic)
    transport.set_socket(ours, "/subscriber")
    impl.add_connection(transport)
    return SimpleNamespace(impl=impl), transport, peer


def scan():
    msg = LaserScan()
    msg.ranges = [1.0] * 720
    return msg


def test_a_subscriber_that_stops_reading_is_dropped_after_the_timeout():
    publisher, transport, peer = publisher_with_subscriber()
    guarded = set()
    bound_blocking([publisher], guarded, timeout=0.5)
    assert transport.socket.gettimeout() == 0.5 and transport in guarded
    started, sent = time.monotonic(), 0
    while publisher.impl.has_connections() and time.monotonic() - started < 10.0:
        publisher.impl.publish(scan())
        sent += 1
    elapsed = time.monotonic() - started
    assert not publisher.impl.has_connections() and transport.done
    assert sent > 1                      # the socket buffers took some messages first
    assert 0.5 <= elapsed < 2.0          # then one send waited the timeout, and no longer
    peer.close()


def test_a_subscriber_that_reads_keeps_its_connection():
    publisher, transport, peer = publisher_with_subscriber()
    bound_blocking([publisher], set(), timeout=0.5)
    received = []

    def read():
        while True:
            data = peer.recv(65536)
            if not data:
                return
            received.append(len(data))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    message = scan()
    for _ in range(2000):                # ~6 MB, far beyond any socket buffer
        publisher.impl.publish(message)
    assert publisher.impl.has_connections() and not transport.done
    transport.close()
    reader.join(5.0)
    assert sum(received) > 2000 * 720 * 4


def test_connections_are_given_a_timeout_once():
    publisher, transport, peer = publisher_with_subscriber()
    guarded = set()
    bound_blocking([publisher], guarded, timeout=0.5)
    transport.socket.settimeout(3.0)     # a later change is left alone
    bound_blocking([publisher], guarded, timeout=0.5)
    assert transport.socket.gettimeout() == 3.0
    bound_blocking([SimpleNamespace()], guarded)   # no rospy internals: nothing happens
    transport.close()
    peer.close()
