"""The simulator node's direct (synchronous) publishing, without a master: a subscriber
that stops reading is dropped after the send timeout instead of blocking the simulation;
one that reads keeps its connection; small messages leave at once (TCP_NODELAY).  And its
warnings stay short whatever the numbers (a /cmd_vel of 1e308 printed 309 digits)."""
import math
import socket
import threading
import time
from types import SimpleNamespace

from hypothesis import given
from hypothesis import strategies as st
from rospy.impl.tcpros_base import TCPROSTransport
from rospy.impl.tcpros_pubsub import TCPROSPub
from rospy.topics import _PublisherImpl
from sensor_msgs.msg import LaserScan

from ndt2d_mapping.nodes.simulator_node import clamp_warning, compact, configure_connections, non_finite_warning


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


def test_a_hostile_cmd_vel_is_warned_about_in_a_few_characters():
    assert clamp_warning((1e308, -1e308), (1.0, -2.0)) == ("/cmd_vel (1e+308 m/s, -1e+308 rad/s) exceeds the robot's "
                                                           "limits; clamped to (1, -2)")
    assert clamp_warning((1.23456, 0.5), (1.0, 0.5)).startswith("/cmd_vel (1.23 m/s, 0.5 rad/s)")
    assert non_finite_warning(math.nan, -math.inf) == "ignoring a non-finite /cmd_vel (linear.x=nan, angular.z=-inf)"
    assert compact(10 ** 400) == "1e+400" and compact("x" * 1000) == "'" + "x" * 56 + "..."
    assert compact(True) == "True" and compact(0.1 + 0.2) == "0.3"


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(-1.0, 1.0), st.floats(-2.0, 2.0))
def test_warnings_stay_short_for_any_numbers(linear, angular, clamped_linear, clamped_angular):
    """Each number in at most 10 characters (-1.11e-308: 3 significant digits and an exponent)."""
    clamp = "/cmd_vel ( m/s,  rad/s) exceeds the robot's limits; clamped to (, )"
    assert len(clamp_warning((linear, angular), (clamped_linear, clamped_angular))) <= len(clamp) + 4 * 10
    ignored = "ignoring a non-finite /cmd_vel (linear.x=, angular.z=)"
    assert len(non_finite_warning(linear, angular)) <= len(ignored) + 2 * 10
