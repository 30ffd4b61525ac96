"""Our pipython gateways: no busy-wait, one idempotent close, per-instance callbacks, prompt loss."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest
from microvis_rs.errors import ConnectionLostError
from microvis_rs.io.gateways import SocketGateway
from pipython import GCSDevice
from pipython.pidevice.interfaces.pigateway import PIGateway

ANSWERS = {"CSV?": "2.0", "ERR?": "0", "POS? X": "X=1.5", "SLOW?": "X=2.5"}


class TinyController:
    """A loopback GCS responder for a handful of lines; ``SLOW?`` answers after ``delay_s``."""

    def __init__(self, delay_s: float = 0.5) -> None:
        self.delay_s = delay_s
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.clients: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            self.clients.append(client)
            threading.Thread(target=self._talk, args=(client,), daemon=True).start()

    def _talk(self, client: socket.socket) -> None:
        buffer = b""
        with client:
            while True:
                try:
                    data = client.recv(4096)
                except OSError:
                    return
                if not data:
                    return
                buffer += data
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    command = line.decode()
                    if command == "SLOW?":
                        time.sleep(self.delay_s)
                    if command in ANSWERS:
                        client.sendall(ANSWERS[command].encode() + b"\n")

    def drop_clients(self) -> None:
        for client in self.clients:
            client.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        self.listener.close()


@pytest.fixture
def controller() -> Iterator[TinyController]:
    server = TinyController()
    yield server
    server.close()


def test_pipython_talks_through_the_gateway(controller: TinyController) -> None:
    gateway = SocketGateway("127.0.0.1", controller.port)
    with GCSDevice(gateway=gateway) as device:
        assert device.qPOS("X") == {"X": 1.5}
    assert list(gateway.sent)[-2:] == ["POS? X\n", "ERR?\n"]


def test_a_waiting_read_does_not_burn_the_cpu(controller: TinyController) -> None:
    gateway = SocketGateway("127.0.0.1", controller.port)
    with GCSDevice(gateway=gateway) as device:
        wall, cpu = time.monotonic(), time.process_time()
        assert device.read("SLOW?") == "X=2.5\n"
        wall, cpu = time.monotonic() - wall, time.process_time() - cpu
    assert wall >= controller.delay_s
    assert cpu < 0.25 * wall  # pipython's own PISocket spins: cpu ~= wall


def test_close_is_idempotent_with_one_owner(controller: TinyController) -> None:
    gateway = SocketGateway("127.0.0.1", controller.port)
    device = GCSDevice(gateway=gateway)
    device.close()
    gateway.close()
    device.close()
    del device  # GCSDevice.__del__ closes once more; an error there would be an unraisable warning
    assert not gateway.connected


def test_callbacks_are_per_gateway(controller: TinyController) -> None:
    before = list(PIGateway._connection_status_changed_callbacks)
    first = SocketGateway("127.0.0.1", controller.port)
    second = SocketGateway("127.0.0.1", controller.port)
    calls: list[object] = []
    first.register_connection_status_changed_callback(calls.append)
    with GCSDevice(gateway=second):
        pass
    assert calls == []  # the other gateway's events do not reach this one
    first.close()
    assert calls == [first]
    assert PIGateway._connection_status_changed_callbacks == before


def test_a_lost_peer_is_reported_at_once(controller: TinyController) -> None:
    gateway = SocketGateway("127.0.0.1", controller.port, timeout_ms=7000)
    with GCSDevice(gateway=gateway) as device:
        controller.drop_clients()
        start = time.monotonic()
        with pytest.raises(ConnectionLostError, match="closed the connection"):
            device.qPOS("X")
        assert time.monotonic() - start < 2.0  # not the 7 s GCS timeout
    with pytest.raises(ConnectionLostError, match="is closed"):
        gateway.send("POS?\n")


def test_connection_refused_is_a_clear_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(
        ConnectionLostError, match=f"cannot connect to the GCS controller at 127.0.0.1:{port}"
    ):
        SocketGateway("127.0.0.1", port)


def test_serial_gateway_over_a_pseudo_terminal() -> None:
    import os

    from microvis_rs.io.gateways import SerialGateway

    master, slave = os.openpty()
    stop = threading.Event()

    def respond() -> None:
        buffer = b""
        while not stop.is_set():
            try:
                buffer += os.read(master, 1024)
            except OSError:
                return
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                answer = ANSWERS.get(line.decode())
                if answer is not None:
                    os.write(master, answer.encode() + b"\n")

    thread = threading.Thread(target=respond, daemon=True)
    thread.start()
    try:
        gateway = SerialGateway(os.ttyname(slave), 115200)
        with GCSDevice(gateway=gateway) as device:
            assert device.qPOS("X") == {"X": 1.5}
        assert not gateway.connected
        gateway.close()  # idempotent
    finally:
        stop.set()
        os.close(slave)
        os.close(master)


def test_missing_serial_port_is_a_clear_error() -> None:
    from microvis_rs.io.gateways import SerialGateway

    with pytest.raises(ConnectionLostError, match="cannot open serial port '/dev/nonexistent-tty'"):
        SerialGateway("/dev/nonexistent-tty", 115200)


@pytest.mark.parametrize(
    ("address", "match"),
    [
        ("tcp://1.2.3.4:50000", "unknown scheme 'tcp'"),
        ("gcs+tcp://", "expected gcs\\+tcp://HOST:PORT"),
        ("gcs+serial://", "expected gcs\\+serial://DEVICE\\?baud=N"),
        ("gcs+usb://", "expected gcs\\+usb://SERIAL\\[\\?pid=0xPID\\]"),
        ("gcs+usb://123?pid=abc", "pid='abc': expected an integer in \\[1, 65535\\]"),
        ("gcs+tcp://192.0.2.10:50000;rm -rf /", "contains spaces or control characters"),
        ("gcs+tcp://192.0.2.10:50000;rm", "port in \\[1, 65535\\]"),
        ("gcs+tcp://192.0.2.10:99999", "port in \\[1, 65535\\]"),
        ("gcs+tcp://192.0.2.10:50000?timeout_ms=abc", "timeout_ms='abc': expected an integer"),
        ("gcs+tcp://user@192.0.2.10:50000", "expected gcs\\+tcp://HOST:PORT"),
        ("gcs+tcp://192.0.2.10:50000/path", "expected gcs\\+tcp://HOST:PORT"),
        ("gcs+tcp://127.0.0.1:1?speed=9", "unknown option\\(s\\) \\['speed'\\]"),
        ("sim://?colour=red", "unknown option\\(s\\) \\['colour'\\]"),
    ],
)
def test_bad_hexapod_addresses(address: str, match: str) -> None:
    from microvis_rs.io import open_hexapod

    with pytest.raises(ValueError, match=match):
        open_hexapod(address)


def test_hexapod_addresses_are_parsed_without_opening_anything() -> None:
    from microvis_rs.io.hexapod import PI_USB_VENDOR_ID, parse_hexapod_address

    tcp = parse_hexapod_address("gcs+tcp://192.0.2.10?timeout_ms=500")
    assert (tcp.scheme, tcp.host, tcp.port, tcp.timeout_ms) == ("tcp", "192.0.2.10", 50000, 500)
    assert parse_hexapod_address("gcs+tcp://[::1]:50001").host == "::1"
    # The documented form, without ?pid=: the product id comes from the PI device with that serial.
    usb = parse_hexapod_address("gcs+usb://119012345")
    assert (usb.scheme, usb.serial_number, usb.pid) == ("usb", "119012345", None)
    assert parse_hexapod_address("gcs+usb://119012345?pid=0x1008").pid == 0x1008
    assert PI_USB_VENDOR_ID == 0x1A72
    serial = parse_hexapod_address("gcs+serial:///dev/ttyUSB0?baud=57600")
    assert (serial.device, serial.baud) == ("/dev/ttyUSB0", 57600)
    assert parse_hexapod_address("sim://?seed=3").seed == 3


def test_usb_without_pid_takes_the_pid_of_the_device_with_that_serial(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from microvis_rs.errors import CannotConnectError
    from microvis_rs.io.hexapod import usb_connector
    from pipython.pidevice.interfaces import piusb

    listed = [{"SerialNumber": "0815", "PID": "0x1234"}, {"SerialNumber": "119012345", "PID": "0x1008"}]
    connected: list[tuple[str, int, int]] = []
    monkeypatch.setattr(piusb.PIUSB, "enumerate", staticmethod(lambda vid=0x1A72, pid=None: listed))

    def refuse(self: object, serial: str, pid: int, vid: int) -> None:
        connected.append((serial, pid, vid))
        raise OSError("no such device here")

    monkeypatch.setattr(piusb.PIUSB, "connect", refuse)
    with pytest.raises(OSError, match="no such device"):
        usb_connector("119012345", None)()
    assert connected == [("119012345", 0x1008, 0x1A72)]
    with pytest.raises(CannotConnectError, match="no PI USB device with that serial number"):
        usb_connector("999", None)()
