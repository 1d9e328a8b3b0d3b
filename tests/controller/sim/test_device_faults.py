"""The emulators' ``--fault KIND[:ARG]@TIME[+DURATION]``: the grammar and its errors, the
kinds each ``--help`` lists, and faults injected by the command line seen by a client of
the emulator in its own process (the official Dynamixel SDK over TCP)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from csm_console.controller.hardware.dynamixel_port import UrlPortHandler
from csm_console.controller.hardware.dynamixel_table import ADDR, HardwareError
from csm_console.controller.sim.device_faults import (
    DYNAMIXEL_FAULTS,
    FIRMWARE_FAULTS,
    ScheduledFault,
    parse_fault,
)
from csm_console.tools.cli import emulate_dynamixel, emulate_firmware


@pytest.mark.parametrize(
    ("text", "parsed"),
    [
        ("overload:3@5s", ScheduledFault("overload:3@5s", "overload", 3, 5.0, None)),
        ("silent@2s+1s", ScheduledFault("silent@2s+1s", "silent", None, 2.0, 1.0)),
        ("silent:2@1.5+250ms", ScheduledFault("silent:2@1.5+250ms", "silent", 2, 1.5, 0.25)),
        ("corrupt-status@4s", ScheduledFault("corrupt-status@4s", "corrupt-status", None, 4, None)),
        (
            "corrupt-status:3@.5s",
            ScheduledFault("corrupt-status:3@.5s", "corrupt-status", 3, 0.5, None),
        ),
        ("drop-link@3s+2s", ScheduledFault("drop-link@3s+2s", "drop-link", None, 3.0, 2.0)),
    ],
)
def test_dynamixel_faults_parse(text: str, parsed: ScheduledFault) -> None:
    assert parse_fault(text, DYNAMIXEL_FAULTS, (1, 2, 3)) == parsed


def test_firmware_faults_parse() -> None:
    fault = parse_fault("restart@6s+500ms", FIRMWARE_FAULTS)
    assert (fault.kind, fault.at_s, fault.for_s) == ("restart", 6.0, 0.5)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("overload:3", "is not a fault: write KIND[:ARG]@TIME[+DURATION]"),
        ("bogus@1s", "unknown fault 'bogus': this emulator offers overload, overheating"),
        ("overload@5s", "overload needs its ID: write overload:ID@TIME"),
        ("overload:x@5s", "ID 'x' is not a whole number"),
        ("overload:9@5s", "no servo with ID 9 on this bus (IDs 1, 2, 3)"),
        ("overload:3@5s+1s", "overload has no duration: drop '+1s'"),
        ("drop-link:2@1s", "drop-link takes no argument"),
        ("silent@soon", "TIME 'soon' is not a time: write 5, 5s, 1.5s or 250ms"),
        ("silent@1s+2min", "DURATION '2min' is not a time"),
        ("silent@-1s", "TIME '-1s' is not a time"),
    ],
)
def test_bad_faults_say_what_to_write(text: str, message: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_fault(text, DYNAMIXEL_FAULTS, (1, 2, 3))
    assert message in str(info.value)


def test_the_command_line_refuses_a_bad_fault(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        emulate_dynamixel(["--tcp", "0", "--fault", "overload:7@1s"])
    assert info.value.code == 2
    assert "argument --fault: 'overload:7@1s': no servo with ID 7" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        emulate_firmware(["--tcp", "0", "--fault", "silent@1s"])
    assert "unknown fault 'silent': this emulator offers restart, drop-link" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        emulate_firmware(["--tcp", "0", "--link", "/tmp/x"])
    assert "--link names a pty" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("command", "kinds"),
    [(emulate_dynamixel, DYNAMIXEL_FAULTS), (emulate_firmware, FIRMWARE_FAULTS)],
)
def test_help_lists_every_fault(command, kinds, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit):
        command(["--help"])
    out = capsys.readouterr().out
    assert "--fault KIND[:ARG]@TIME[+DURATION]" in out and "--link PATH" in out
    for name in kinds:
        assert f"\n  {name}" in out, name


def wait_until(pred, timeout: float) -> float:  # type: ignore[no-untyped-def]
    """Seconds until ``pred()`` (polled every 20 ms); fails after ``timeout``."""
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "not within the wait"
        time.sleep(0.02)
    return time.monotonic() - t0


def test_faults_from_the_command_line_reach_a_client() -> None:
    """``--fault overload:2@0.8s --fault silent:3@0.8s+0.6s``: servo 2 reports an
    overload from 0.8 s on (servo 1 never does), servo 3 answers no ping from 0.8 s to
    1.4 s."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "csm_console.tools.cli",
            "emulate-dynamixel",
            "--tcp",
            "0",
            "--fault",
            "overload:2@0.8s",
            "--fault",
            "silent:3@0.8s+0.6s",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        port = UrlPortHandler(proc.stdout.readline().strip())
        assert port.openPort()
        ph = PacketHandler(2.0)

        def error(dxl_id: int) -> int:
            value, result, _ = ph.read1ByteTxRx(port, dxl_id, ADDR.HARDWARE_ERROR_STATUS)
            assert result == COMM_SUCCESS
            return int(value)

        def answers(dxl_id: int) -> bool:
            return bool(ph.ping(port, dxl_id)[1] == COMM_SUCCESS)

        assert error(2) == 0 and answers(3)
        wait_until(lambda: error(2) == HardwareError.OVERLOAD, 5.0)
        wait_until(lambda: not answers(3), 5.0)
        wait_until(lambda: answers(3), 5.0)
        assert error(1) == 0
        port.closePort()
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0
    assert proc.stderr is not None
    log = proc.stderr.read()
    assert "fault overload:2@0.8s" in log and "end of silent:3@0.8s+0.6s" in log, log
