"""A test double of the part of pipython's GCSDevice that microvis_rs.io.hexapod calls.

Every call is appended to ``wire`` as ``(command, args)`` so tests can prove what was sent; moves
take ``settle_polls`` ONT? queries to finish; ``drop_link()`` (or ``drop_on = "MVR"``) makes the next
call (or that command) fail like a closed socket, and ``connect`` then hands out a fresh connection.
"""

from __future__ import annotations

from typing import Any

from microvis_rs.errors import ConnectionLostError
from pipython import GCSError

AXES = ["X", "Y", "Z", "U", "V", "W"]
TMN = {"X": -20.0, "Y": -20.0, "Z": -6.5, "U": -10.0, "V": -10.0, "W": -30.0}
TMX = {"X": 20.0, "Y": 20.0, "Z": 6.5, "U": 10.0, "V": 10.0, "W": 30.0}


class FakeController:
    """The controller's state, shared by the successive fake connections to it."""

    def __init__(self, *, referenced: bool = True, settle_polls: int = 2) -> None:
        self.pos = dict.fromkeys(AXES, 0.0)
        self.target = dict.fromkeys(AXES, 0.0)
        self.referenced = referenced
        self.servo = False
        self.settle_polls = settle_polls
        self.polls_left = 0
        self.wire: list[tuple[str, Any]] = []
        self.link_up = True
        self.connections = 0
        self.refuse_connections = 0
        self.drop_on: str | None = None  # the link drops when this command is sent

    def connect(self) -> FakeGCSDevice:
        if self.refuse_connections:
            self.refuse_connections -= 1
            raise ConnectionLostError("fake: connection refused")
        self.link_up = True
        self.connections += 1
        return FakeGCSDevice(self)

    def drop_link(self) -> None:
        self.link_up = False


class FakeGCSDevice:
    def __init__(self, controller: FakeController) -> None:
        self.c = controller
        self.closed = False

    def _io(self, command: str, args: Any = None) -> None:
        if command == self.c.drop_on:
            self.c.drop_on = None
            self.c.link_up = False
        if self.closed or not self.c.link_up:
            raise ConnectionLostError("fake: the controller closed the connection")
        self.c.wire.append((command, args))

    def _settle(self) -> None:
        if self.c.polls_left > 0:
            self.c.polls_left -= 1
            if self.c.polls_left == 0:
                self.c.pos = dict(self.c.target)

    def qIDN(self) -> str:
        self._io("*IDN?")
        return "(c)2026 Physik Instrumente (PI), C-887.52, 0, 1.0.0\n"

    def qSAI(self) -> list[str]:
        self._io("SAI?")
        return list(AXES)

    def qSVO(self, axes: list[str]) -> dict[str, bool]:
        self._io("SVO?", axes)
        return dict.fromkeys(axes, self.c.servo)

    def SVO(self, axes: list[str], values: list[bool]) -> None:
        self._io("SVO", (axes, values))
        self.c.servo = all(values)

    def qFRF(self, axes: list[str]) -> dict[str, bool]:
        self._io("FRF?", axes)
        return dict.fromkeys(axes, self.c.referenced)

    def FRF(self, axes: list[str]) -> None:
        self._io("FRF", axes)
        self.c.referenced = True

    def IsControllerReady(self) -> bool:
        self._io("#7")
        return True

    def qTMN(self, axes: list[str]) -> dict[str, float]:
        self._io("TMN?", axes)
        return {a: TMN[a] for a in axes}

    def qTMX(self, axes: list[str]) -> dict[str, float]:
        self._io("TMX?", axes)
        return {a: TMX[a] for a in axes}

    def qVLS(self) -> float:
        self._io("VLS?")
        return 1.0

    def VLS(self, value: float) -> None:
        self._io("VLS", value)

    def qSPI(self, axes: list[str]) -> dict[str, float]:
        self._io("SPI?", axes)
        return {"R": 0.0, "S": 0.0, "T": 10.0}

    def qKEN(self) -> dict[str, str]:
        self._io("KEN?")
        return {"ZERO": "ZERO"}

    def qMOV(self, axes: list[str]) -> dict[str, float]:
        self._io("MOV?", axes)
        return {a: self.c.target[a] for a in axes}

    def qPOS(self, axes: list[str]) -> dict[str, float]:
        self._io("POS?", axes)
        return {a: self.c.pos[a] for a in axes}

    def qONT(self, axes: list[str]) -> dict[str, bool]:
        self._io("ONT?", axes)
        self._settle()
        return dict.fromkeys(axes, self.c.polls_left == 0)

    def _start(self, target: dict[str, float]) -> None:
        if not self.c.servo or not self.c.referenced:
            raise GCSError(5)
        if any(not TMN[a] <= v <= TMX[a] for a, v in target.items()):
            raise GCSError(7)
        self.c.target.update(target)
        self.c.polls_left = self.c.settle_polls

    def qVMO(self, target: dict[str, float]) -> bool:
        """Coupled rotations, as on a hexapod: (U/10)^2 + (V/10)^2 + (W/30)^2 <= 1."""
        self._io("VMO?", dict(target))
        return sum((target.get(a, 0.0) / TMX[a]) ** 2 for a in "UVW") <= 1.0

    def MOV(self, command: dict[str, float]) -> None:
        self._io("MOV", dict(command))
        self._start(dict(command))

    def MVR(self, command: dict[str, float]) -> None:
        self._io("MVR", dict(command))
        self._start({a: self.c.target[a] + d for a, d in command.items()})

    def HLT(self, axes: Any = None, noraise: bool = False) -> None:
        self._io("HLT", axes)
        self.c.polls_left = 0
        self.c.target = dict(self.c.pos)

    def close(self) -> None:
        self.closed = True
