"""Faults of the emulated devices on a schedule: what ``csm-console emulate-dynamixel``
and ``emulate-firmware`` take as ``--fault``, so that a lab can rehearse each fault the
tests inject without writing Python (docs/hardware-dynamixel.md, docs/serial-protocol.md).

The grammar of one fault (:func:`parse_fault`)::

    KIND[:ARG]@TIME[+DURATION]

``TIME`` is counted from the moment the emulator serves, ``DURATION`` from ``TIME``;
both are seconds, written ``5``, ``5s``, ``1.5s`` or ``250ms``. ``ARG`` is a whole
number (a servo ID, a count). For example ``overload:3@5s`` (servo 3 overloads 5 s after
the start), ``silent@2s+1s`` (no servo answers from 2 s to 3 s), ``corrupt-status@4s``,
``restart@6s+0.5s`` (the firmware resets and stays silent for 0.5 s) and
``drop-link@3s+2s`` (the host's link is cut for 2 s).

Which kinds each emulator offers: :data:`DYNAMIXEL_FAULTS` and :data:`FIRMWARE_FAULTS`;
:class:`FaultSchedule` applies parsed faults at their times in a thread of its own.
"""

from __future__ import annotations

import logging
import re
import textwrap
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from csm_console.controller.hardware.dynamixel_table import HardwareError

__all__ = [
    "DYNAMIXEL_FAULTS",
    "FIRMWARE_FAULTS",
    "FaultKind",
    "FaultSchedule",
    "ScheduledFault",
    "describe_faults",
    "parse_fault",
]

log = logging.getLogger(__name__)


class Served(Protocol):
    """What a fault acts on: a served device (:mod:`csm_console.controller.sim.servers`)."""

    @property
    def device(self) -> Any: ...

    def drop_link(self, down_s: float) -> str: ...


Action = Callable[[Served, int | None, float | None], str]
"""(server, ARG or None, DURATION in s or None) → what was done, for the log."""


@dataclass(frozen=True)
class FaultKind:
    """One kind of fault an emulator offers.

    Attributes:
        help: one line for ``--help``.
        start: applies the fault; returns what it did.
        arg: what ARG is ("ID", "COUNT"), or None when the kind takes none.
        arg_required: the kind needs its ARG.
        lasting: the kind takes a +DURATION.
        end: undoes the fault DURATION after it started (None: the start action takes
            the duration itself, as a restart's downtime).
    """

    help: str
    start: Action
    arg: str | None = None
    arg_required: bool = False
    lasting: bool = False
    end: Action | None = None


@dataclass(frozen=True)
class ScheduledFault:
    """A parsed ``--fault``: its kind's name, ARG, TIME and DURATION (s)."""

    text: str
    kind: str
    arg: int | None
    at_s: float
    for_s: float | None


_FAULT = re.compile(r"(?P<kind>[a-z][a-z-]*)(?::(?P<arg>[^@]*))?@(?P<at>[^+]*)(?:\+(?P<for>.*))?")
_SECONDS = re.compile(r"(?P<value>\d+(?:\.\d*)?|\.\d+)(?P<unit>s|ms)?")


def _seconds(text: str, what: str, fault: str) -> float:
    m = _SECONDS.fullmatch(text)
    if m is None:
        raise ValueError(f"{fault!r}: {what} {text!r} is not a time: write 5, 5s, 1.5s or 250ms")
    value = float(m["value"])
    return value / 1000.0 if m["unit"] == "ms" else value


def parse_fault(
    text: str, kinds: Mapping[str, FaultKind], servo_ids: Collection[int] = ()
) -> ScheduledFault:
    """Parse ``KIND[:ARG]@TIME[+DURATION]`` against an emulator's ``kinds`` (and, for a
    kind whose ARG is a servo ID, against the bus's ``servo_ids`` when given).

    Raises:
        ValueError: the text does not follow the grammar, names a kind the emulator
            does not offer or a servo the bus lacks, lacks or adds an ARG or a DURATION
            its kind does not take (the message says what to write instead).
    """
    m = _FAULT.fullmatch(text.strip())
    if m is None:
        raise ValueError(
            f"{text!r} is not a fault: write KIND[:ARG]@TIME[+DURATION], e.g. {_example(kinds)}"
        )
    name = m["kind"]
    kind = kinds.get(name)
    if kind is None:
        raise ValueError(f"unknown fault {name!r}: this emulator offers {', '.join(kinds)}")
    arg: int | None = None
    if m["arg"] is not None:
        if kind.arg is None:
            raise ValueError(f"{text!r}: {name} takes no argument: write {name}@TIME")
        if not m["arg"].isdigit():
            raise ValueError(f"{text!r}: {kind.arg} {m['arg']!r} is not a whole number")
        arg = int(m["arg"])
        if kind.arg == "ID" and servo_ids and arg not in servo_ids:
            ids = ", ".join(map(str, servo_ids))
            raise ValueError(f"{text!r}: no servo with ID {arg} on this bus (IDs {ids})")
    elif kind.arg_required:
        raise ValueError(f"{text!r}: {name} needs its {kind.arg}: write {name}:{kind.arg}@TIME")
    at_s = _seconds(m["at"], "TIME", text)
    for_s = None
    if m["for"] is not None:
        if not kind.lasting:
            raise ValueError(f"{text!r}: {name} has no duration: drop '+{m['for']}'")
        for_s = _seconds(m["for"], "DURATION", text)
    return ScheduledFault(text.strip(), name, arg, at_s, for_s)


def _example(kinds: Mapping[str, FaultKind]) -> str:
    name, kind = next(iter(kinds.items()))
    return f"{name}:1@5s" if kind.arg_required else f"{name}@5s"


def describe_faults(kinds: Mapping[str, FaultKind]) -> str:
    """The kinds and the grammar, for an emulator's ``--help``."""
    lines = ["faults (--fault KIND[:ARG]@TIME[+DURATION], TIME from the start, s or ms):"]
    for name, kind in kinds.items():
        arg = f":{kind.arg}" if kind.arg and kind.arg_required else ""
        arg = arg or (f"[:{kind.arg}]" if kind.arg else "")
        lasting = "[+DURATION]" if kind.lasting else ""
        lines.append(f"  {name}{arg}@TIME{lasting}")
        lines += textwrap.wrap(kind.help, 84, initial_indent=" " * 6, subsequent_indent=" " * 6)
    return "\n".join(lines)


class FaultSchedule:
    """Applies ``faults`` to ``server`` at their times (s after :meth:`start`), in a
    thread of its own; each start and end is logged at INFO."""

    def __init__(
        self, server: Served, faults: Sequence[ScheduledFault], kinds: Mapping[str, FaultKind]
    ) -> None:
        self.server = server
        events: list[tuple[float, str, Callable[[], str]]] = []
        for f in faults:
            kind = kinds[f.kind]
            events.append((f.at_s, f.text, self._bind(kind.start, f)))
            if kind.end is not None and f.for_s is not None:
                events.append((f.at_s + f.for_s, f"end of {f.text}", self._bind(kind.end, f)))
        self._events = sorted(events, key=lambda e: e[0])
        self.applied: list[tuple[float, str]] = []
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name="device-faults", daemon=True)

    def _bind(self, action: Action, f: ScheduledFault) -> Callable[[], str]:
        return lambda: action(self.server, f.arg, f.for_s)

    def start(self) -> FaultSchedule:
        if self._events:
            self._thread.start()
        return self

    def _run(self) -> None:
        t0 = time.monotonic()
        for at_s, text, apply in self._events:
            if self._halt.wait(max(0.0, t0 + at_s - time.monotonic())):
                return
            try:
                done = apply()
            except Exception:  # a fault that cannot be applied must not end the emulator
                log.exception("fault %s failed", text)
                continue
            self.applied.append((time.monotonic() - t0, text))
            log.info("fault %s at %.2f s: %s", text, time.monotonic() - t0, done)

    def close(self) -> None:
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


# --- the kinds ---------------------------------------------------------------------------


def _servo_ids(server: Served, dxl_id: int | None) -> list[int]:
    ids = [s.id for s in server.device.servos]
    if dxl_id is None:
        return ids
    if dxl_id not in ids:
        raise KeyError(f"no servo with ID {dxl_id} on the bus (IDs {ids})")
    return [dxl_id]


def _hardware_error(bit: HardwareError, text: str) -> FaultKind:
    def start(server: Served, dxl_id: int | None, _: float | None) -> str:
        (one,) = _servo_ids(server, dxl_id)
        server.device.inject_hardware_error(one, bit)
        return f"servo {one}: {text}, its torque is off until the host reboots it"

    return FaultKind(
        f"servo ID latches {text}: its torque goes off until a reboot (the console's Reset)",
        start,
        arg="ID",
        arg_required=True,
    )


def _silent(on: bool) -> Action:
    def act(server: Served, dxl_id: int | None, _: float | None) -> str:
        ids = _servo_ids(server, dxl_id)
        for one in ids:
            server.device.set_silent(one, on)
        return f"servo {', '.join(map(str, ids))} {'silent' if on else 'answers again'}"

    return act


def _corrupt(server: Served, count: int | None, _: float | None) -> str:
    server.device.corrupt_next_status(count or 1)
    return f"the next {count or 1} status packet(s) carry a flipped byte"


def _drop_link(server: Served, _: int | None, down_s: float | None) -> str:
    return server.drop_link(down_s or 0.0)


def _restart(server: Served, _: int | None, down_s: float | None) -> str:
    server.device.restart(downtime_s=down_s or 0.0)
    return f"firmware reset: drives off, session lost, silent for {down_s or 0.0:.2f} s"


_DROP_LINK = FaultKind(
    "the host's link is cut (TCP: connection closed; pty: closed and made again at the "
    "same --link path) and stays down for DURATION (default 0)",
    _drop_link,
    lasting=True,
)

DYNAMIXEL_FAULTS: Mapping[str, FaultKind] = {
    "overload": _hardware_error(HardwareError.OVERLOAD, "an overload"),
    "overheating": _hardware_error(HardwareError.OVERHEATING, "overheating"),
    "voltage": _hardware_error(HardwareError.INPUT_VOLTAGE, "an input voltage error"),
    "encoder": _hardware_error(HardwareError.MOTOR_ENCODER, "a motor encoder error"),
    "shock": _hardware_error(HardwareError.ELECTRICAL_SHOCK, "an electrical shock"),
    "silent": FaultKind(
        "servo ID (default: every servo) stops answering, for DURATION (default: for good)",
        _silent(True),
        arg="ID",
        lasting=True,
        end=_silent(False),
    ),
    "corrupt-status": FaultKind(
        "the next COUNT (default 1) status packets carry a flipped byte (a CRC error)",
        _corrupt,
        arg="COUNT",
    ),
    "drop-link": _DROP_LINK,
}
"""The Dynamixel bus emulator's faults (``csm-console emulate-dynamixel --fault``)."""

FIRMWARE_FAULTS: Mapping[str, FaultKind] = {
    "restart": FaultKind(
        "the firmware resets (drives off, session lost, fault RESET latched) and is silent "
        "for DURATION (default 0)",
        _restart,
        lasting=True,
    ),
    "drop-link": _DROP_LINK,
}
"""The firmware emulator's faults (``csm-console emulate-firmware --fault``)."""
