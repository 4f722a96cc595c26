"""The simulator node's direct (synchronous) publishing, without a master: a subscriber
that stops reading is dropped after the send timeout instead of blocking the simulation;
one that reads keeps its connection; small messages leave at once (TCP_NODELAY)."""
import socket
import threading
import time
from types import SimpleNamespace

from rospy.impl.tcpros_base import TCPROSTransport
from rospy.impl.tcpros_pubsub import TCPROSPub
from rospy.topics import _PublisherImpl
from sensor_msgs.msg import LaserScan

from ndt2d_mapping.nodes.simulator_node import configure_connections


def publisher_with_subscriber(topic="/laser", receive_buffer=None):
    """A rospy publisher implementation (queue_size None: writes in the caller's thread)
    with one TCPROS connection over a socket pair; (publisher, transport, the peer's socket)."""
    impl = _PublisherImpl(topic, LaserScan)
    with socket.socket() as server:          # a TCP connection over loopback, as rospy's
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        peer = socket.socket()
        if receive_buffer:
            peer.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        peer.connect(server.getsockname())
        ours, _ = server.accept()
    transport = TCPROSTransport(TCPROSPub(topic, LaserScan), topic)
    transport.set_socket(ours, "/subscriber")
    impl.add_connection(transport)
    return SimpleNamespace(impl=impl), transport, peer


def scan():
    msg = LaserScan()
    msg.ranges = [1.0] * 720
    return msg


def test_a_subscriber_that_stops_reading_is_dropped_after_the_timeout():
    publisher, transport, peer = publisher_with_subscriber(receive_buffer=4096)   # fills up soon
    guarded = set()
    configure_connections([publisher], guarded, timeout=0.5)
    assert transport.socket.gettimeout() == 0.5 and transport in guarded
    assert transport.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
    started, sent, longest = time.monotonic(), 0, 0.0
    while publisher.impl.has_connections() and time.monotonic() - started < 30.0:
        before = time.monotonic()
        publisher.impl.publish(scan())
        longest = max(longest, time.monotonic() - before)
        sent += 1
    assert not publisher.impl.has_connections() and transport.done
    assert sent > 1                      # the socket buffers took some messages first,
    assert 0.5 <= longest < 1.5          # then one send waited the timeout, and no longer
    peer.close()


def test_a_subscriber_that_reads_keeps_its_connection():
    publisher, transport, peer = publisher_with_subscriber()
    configure_connections([publisher], set(), timeout=0.5)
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
    transport.close()                    # the peer then reads what is left, and the end
    reader.join(30.0)
    assert not reader.is_alive() and sum(received) > 2000 * 720 * 4


def test_connections_are_given_a_timeout_once():
    publisher, transport, peer = publisher_with_subscriber()
    guarded = set()
    configure_connections([publisher], guarded, timeout=0.5)
    transport.socket.settimeout(3.0)     # a later change is left alone
    configure_connections([publisher], guarded, timeout=0.5)
    assert transport.socket.gettimeout() == 3.0
    configure_connections([SimpleNamespace()], guarded)   # no rospy internals: nothing happens
    transport.close()
    peer.close()
