"""The hand part of the ``ur`` driver: open, close with a force, is-holding.

Backends (``--driver-opt hand=...``):

* ``robotiq``: a Robotiq 2F gripper through the URCap's ASCII socket on the controller
  (port 63352): ``SET ACT 1``, ``SET GTO 1``, ``SET SPE n``, ``SET FOR n``, ``SET POS n``
  (0 open ... 255 closed), each answered ``ack``; ``GET OBJ`` tells whether it holds
  something (1 or 2: stopped on an object; 3: at the requested position, nothing held).
* ``serial``: a lab-made hand on a serial port (pyserial), ASCII lines ending in ``\\n``:

  ==================  =====================  ==========================================
  command             reply                  meaning
  ==================  =====================  ==========================================
  ``PING``            ``PONG``               the hand is there
  ``OPEN``            ``OK``                 open fully (reply when open)
  ``CLOSE <f>``       ``OK``                 close with force ``f`` % (0-100), reply
                                             when the fingers stopped
  ``HOLD?``           ``HOLD 1`` / ``HOLD 0``  whether the fingers stopped on an object
  ==================  =====================  ==========================================

  Any other reply (``ERR <text>``) is a fault.
* ``manual``: the operator is asked on the terminal and answers within a timeout.
* ``twin``: closes on the twin world's bottle under the TCP.

Every wait has a timeout (:class:`DriverTimeout`).
"""

from __future__ import annotations

import abc
import select
import socket
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from avgcli.drivers.base import DriverError, DriverTimeout
from avgcli.drivers.ur.faults import FaultPlan
from avgcli.drivers.ur.twin import TwinWorld

ROBOTIQ_PORT = 63352


class Hand(abc.ABC):
    kind = "hand"

    def connect(self, timeout: float) -> None:  # noqa: B027 - optional for a backend
        """Open the connection."""

    def disconnect(self) -> None:  # noqa: B027
        """Release; must not raise."""

    @abc.abstractmethod
    def open(self) -> None:
        """Open the fingers (release what is held)."""

    @abc.abstractmethod
    def close(self, force: float) -> bool:
        """Close with ``force`` in [0, 1]; returns whether an object is held."""

    @abc.abstractmethod
    def holding(self) -> bool:
        """Whether the fingers hold an object now."""


class TwinHand(Hand):
    """Grasps the bottle of the twin world under the TCP (``tcp()``: robot-frame metres)."""

    kind = "twin"

    def __init__(
        self, world: TwinWorld, tcp: Callable[[], np.ndarray], faults: FaultPlan | None = None
    ) -> None:
        self.world, self.tcp, self.faults = world, tcp, faults or FaultPlan()
        self.is_open = True
        self.last_release = ""

    def open(self) -> None:
        self.is_open = True
        self.last_release = self.world.release_at(self.tcp())

    def close(self, force: float) -> bool:
        self.is_open = False
        if self.faults.take_grasp_fault():
            return False
        return self.world.grasp_at(self.tcp())

    def holding(self) -> bool:
        return self.world.held is not None and not self.is_open


class RobotiqHand(Hand):
    """Robotiq 2F over the controller's gripper socket (``host:63352``)."""

    kind = "robotiq"

    def __init__(
        self,
        host: str,
        port: int = ROBOTIQ_PORT,
        timeout: float = 5.0,
        connect: Callable[..., Any] | None = None,
    ) -> None:
        self.host, self.port, self.timeout = host, port, timeout
        self._connect = connect or socket.create_connection
        self.sock: Any = None
        self._buf = b""

    def connect(self, timeout: float) -> None:
        try:
            self.sock = self._connect((self.host, self.port), timeout=timeout)
            self.sock.settimeout(self.timeout)
        except TimeoutError as e:
            raise DriverTimeout(
                f"ur: no answer from the gripper socket {self.host}:{self.port} within "
                f"{timeout:g} s"
            ) from e
        except OSError as e:
            raise DriverError(
                f"ur: cannot connect to the gripper socket {self.host}:{self.port} ({e}); is "
                "the Robotiq URCap installed and the gripper activated?"
            ) from e
        if self._get("STA") != 3:
            self._set("ACT", 1)
            self._wait(lambda: self._get("STA") == 3, "activation")
        self._set("GTO", 1)
        self._set("SPE", 255)

    def disconnect(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
        self.sock = None

    def _line(self, cmd: str) -> str:
        if self.sock is None:
            raise DriverError("ur: the gripper is not connected")
        try:
            self.sock.sendall((cmd + "\n").encode("ascii"))
            deadline = time.monotonic() + self.timeout
            while b"\n" not in self._buf:
                if time.monotonic() > deadline:
                    raise TimeoutError
                chunk = self.sock.recv(1024)
                if not chunk:
                    raise DriverError(
                        f"ur: the gripper socket {self.host}:{self.port} closed during {cmd!r}"
                    )
                self._buf += chunk
        except TimeoutError as e:
            raise DriverTimeout(
                f"ur: the gripper did not answer {cmd!r} within {self.timeout:g} s"
            ) from e
        except OSError as e:
            raise DriverError(f"ur: the gripper socket failed during {cmd!r}: {e}") from e
        line, _, self._buf = self._buf.partition(b"\n")
        return line.decode("ascii", "replace").strip()

    def _set(self, var: str, value: int) -> None:
        reply = self._line(f"SET {var} {int(value)}")
        if reply != "ack":
            raise DriverError(f"ur: the gripper answered {reply!r} to SET {var} {value}")

    def _get(self, var: str) -> int:
        reply = self._line(f"GET {var}")
        name, _, value = reply.partition(" ")
        if name != var or not value.strip().lstrip("-").isdigit():
            raise DriverError(f"ur: the gripper answered {reply!r} to GET {var}")
        return int(value)

    def _wait(self, ok: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self.timeout
        while not ok():
            if time.monotonic() > deadline:
                raise DriverTimeout(f"ur: the gripper did not finish {what} in {self.timeout:g} s")
            time.sleep(0.02)

    def open(self) -> None:
        self._set("POS", 0)
        self._wait(lambda: self._get("OBJ") != 0, "opening")

    def close(self, force: float) -> bool:
        self._set("FOR", round(255 * min(max(force, 0.0), 1.0)))
        self._set("POS", 255)
        self._wait(lambda: self._get("OBJ") != 0, "closing")
        return self.holding()

    def holding(self) -> bool:
        return self._get("OBJ") in (1, 2)


class SerialHand(Hand):
    """A lab-made hand over pyserial; see the command table in the module docstring."""

    kind = "serial"

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        timeout: float = 5.0,
        serial_factory: Callable[..., Any] | None = None,
    ) -> None:
        self.port, self.baud, self.timeout = port, baud, timeout
        self._factory = serial_factory
        self.dev: Any = None

    def connect(self, timeout: float) -> None:
        factory = self._factory
        if factory is None:
            try:
                import serial
            except ImportError as e:
                raise DriverError(
                    "ur: hand=serial needs pyserial; run: pip install -e '.[ur]'"
                ) from e
            factory = serial.Serial
        try:
            self.dev = factory(self.port, self.baud, timeout=self.timeout)
        except (OSError, ValueError) as e:
            raise DriverError(f"ur: cannot open the hand's serial port {self.port}: {e}") from e
        if self._ask("PING") != "PONG":
            raise DriverError(f"ur: no hand answers PING on {self.port}")

    def disconnect(self) -> None:
        if self.dev is not None:
            try:
                self.dev.close()
            except Exception:  # already gone
                pass
        self.dev = None

    def _ask(self, cmd: str) -> str:
        if self.dev is None:
            raise DriverError("ur: the hand is not connected")
        try:
            self.dev.write((cmd + "\n").encode("ascii"))
            raw = self.dev.readline()
        except OSError as e:
            raise DriverError(f"ur: the hand's serial port failed during {cmd!r}: {e}") from e
        if not raw:
            raise DriverTimeout(f"ur: the hand did not answer {cmd!r} within {self.timeout:g} s")
        return bytes(raw).decode("ascii", "replace").strip()

    def _ok(self, cmd: str) -> None:
        reply = self._ask(cmd)
        if reply != "OK":
            raise DriverError(f"ur: the hand answered {reply!r} to {cmd!r}")

    def open(self) -> None:
        self._ok("OPEN")

    def close(self, force: float) -> bool:
        self._ok(f"CLOSE {round(100 * min(max(force, 0.0), 1.0))}")
        return self.holding()

    def holding(self) -> bool:
        reply = self._ask("HOLD?")
        if reply not in ("HOLD 0", "HOLD 1"):
            raise DriverError(f"ur: the hand answered {reply!r} to 'HOLD?'")
        return reply == "HOLD 1"


def terminal_ask(prompt: str, timeout: float) -> str | None:
    """Print ``prompt`` and read one line from the terminal; None after ``timeout`` s."""
    if not sys.stdin.isatty():
        raise DriverError("ur: hand=manual needs a terminal to ask the operator")
    print(prompt, end=" ", flush=True)
    ready, _, _ = select.select([sys.stdin], [], [], timeout)
    if not ready:
        return None
    return sys.stdin.readline().strip()


class ManualHand(Hand):
    """The operator opens and closes the hand and says whether it holds the bottle."""

    kind = "manual"

    def __init__(
        self, timeout: float = 120.0, ask: Callable[[str, float], str | None] | None = None
    ) -> None:
        self.timeout = timeout
        self.ask = ask or terminal_ask
        self._holding = False

    def _confirm(self, prompt: str) -> str:
        answer = self.ask(prompt, self.timeout)
        if answer is None:
            raise DriverTimeout(f"ur: no answer from the operator within {self.timeout:g} s")
        return answer.lower()

    def open(self) -> None:
        self._confirm("Open the hand, then press Enter.")
        self._holding = False

    def close(self, force: float) -> bool:
        answer = self._confirm("Close the hand on the bottle. Does it hold it? [y/n]")
        self._holding = answer.startswith("y")
        return self._holding

    def holding(self) -> bool:
        return self._holding
