"""The serial (firmware protocol) driver over a real pty whose emulator goes away:
``csm-console emulate-firmware --pty --link PATH`` killed with SIGKILL and started again
at the same path, and the same emulator closing its pty and making a new one
(``--fault drop-link``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from csm_console.controller.hardware.serial_robot import LinkDownError, SerialRobot
from tests.controller.hardware.conftest import EmulatorProcess, wait_for


def emulator(link: Path, *faults: str) -> EmulatorProcess:
    args = ["emulate-firmware", "--pty", "--link", str(link)]
    for fault in faults:
        args += ["--fault", fault]
    return EmulatorProcess(*args)


def test_the_driver_reopens_the_pty_path_of_a_restarted_emulator(
    tmp_path: Path, emulators: list[EmulatorProcess]
) -> None:
    link = tmp_path / "firmware"
    emulators.append(first := emulator(link))
    assert first.url == str(link) and link.is_symlink()
    robot = SerialRobot(str(link))
    robot.connect()
    try:
        robot.enable()
        assert wait_for(lambda: robot.enabled, 1.0) is not None
        first.kill()  # the pty's master goes with the process; the link now dangles
        assert wait_for(lambda: not robot.connected, 2.0) is not None
        with pytest.raises(LinkDownError):
            robot.enable()
        emulators.append(emulator(link))  # a new pty, named by the same link
        took = wait_for(lambda: robot.connected, 10.0)
        assert took is not None, robot.status()
        status = robot.status()
        assert status["reconnects"] == 1 and not status["enabled"], status
        robot.enable()  # only the operator's start enables
        assert wait_for(lambda: robot.enabled, 1.0) is not None
        print(f"\npty path reopened {took:.2f} s after the emulator was started again")
    finally:
        robot.close()


def test_a_restart_and_a_dropped_pty_from_the_command_line(
    tmp_path: Path, emulators: list[EmulatorProcess]
) -> None:
    """``--fault restart@T`` resets the firmware (the driver handshakes again);
    ``--fault drop-link@T+D`` closes its pty at T and makes a new one D later, at the
    same link: the driver notices the closed pty and reopens the link."""
    link = tmp_path / "firmware"
    emulators.append(emulator(link, "restart@0.5s", "drop-link@1.5s+0.3s"))
    robot = SerialRobot(str(link))
    robot.connect()
    try:
        old = link.resolve()
        assert wait_for(lambda: robot.status()["firmware_resets"] == 1, 5.0) is not None
        assert wait_for(lambda: robot.status()["reconnects"] == 1, 5.0) is not None
        assert wait_for(lambda: not robot.connected, 5.0) is not None
        assert wait_for(lambda: robot.connected, 5.0) is not None, robot.status()
        status = robot.status()
        assert status["reconnects"] == 2, status
        assert "read failed" in (status["last_link_fault"] or ""), status
        assert link.resolve().exists() and link.is_symlink()
        print(f"\npty {old} → {link.resolve()}")
    finally:
        robot.close()
