"""The joint firmware in C (``firmware/``) on simavr's ATmega2560, its step output moving
the simulated world's robot: the device side of an emulator rig whose joints are driven
by the MCU (docs/rig-avr.toml, docs/firmware.md).

:class:`SimavrFirmware` runs the harness (``firmware/build/simavr-harness``, built by
``make -C firmware all harness``) on the firmware's ELF. The harness bridges the MCU's
USART0 to a pty, which the console opens with its ordinary serial driver, and prints the
joints' true angles, decoded from the step/dir pins, every millisecond of simulated time
(``--angles``). Those become the world robot's state and history
(:meth:`~csm_console.controller.sim.robot.SimRobot.record`), which the world's cameras
render and its ground truth reads: no joint model of the project's own moves the robot,
only the steps the firmware sent (a stepper without lost steps: the harness models no
motor).

Time: the harness paces simulated time to the wall clock and stamps each sample with
the ``CLOCK_MONOTONIC`` time it is paced to (Python's :func:`time.monotonic`), which is
put on the loop's clock. It catches up at most :data:`CATCH_UP_MS` when it falls behind
(a loaded host) and beyond that lets the MCU's clock run late, never fast, so that the
firmware's watchdog never sees the host's commands closer than they were sent.

Power-on: the firmware counts its angle from ``FW_POWER_ON_ANGLE_RAD`` (0 rad) until it
homes, so the robot is switched on with its encoders reading that: true angles 0 less
the drawn robot's encoder offsets (the world's encoders and the firmware's count then
agree, to a step).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

from csm_console.controller.sim.robot import SimRobot

__all__ = ["POWER_ON_ANGLE_RAD", "SimavrFirmware", "default_firmware_build"]

log = logging.getLogger(__name__)

POWER_ON_ANGLE_RAD = 0.0
"""The angle the firmware assumes its joints stand at when it starts (fw_config.h
``FW_POWER_ON_ANGLE_RAD``), rad."""

START_TIMEOUT_S = 10.0  # the harness prints its pty, link and t0 within this, s
CATCH_UP_MS = 5  # the harness runs flat out to catch up at most this far behind, ms


def default_firmware_build() -> Path:
    """``firmware/build`` of the source tree this package lies in."""
    return Path(__file__).resolve().parents[3] / "firmware" / "build"


class SimavrFirmware:
    """The firmware's ELF in the simavr harness, driving ``robot`` with its steps.

    Args:
        robot: the simulated world's robot, not moved yet; from :meth:`start` on only
            the harness's samples move it.
        clock: the loop's clock, s (monotonic).
        build_dir: holds ``csm-firmware.elf`` and ``simavr-harness``.

    Attributes:
        lock: held while the robot is updated or read; take it to read ``robot``.
        port: the path the console opens (a link to the harness's pty), once started.
        report: what the harness printed on stderr when it stopped (its timing figures).

    Raises:
        FileNotFoundError: the ELF or the harness is not built.
    """

    def __init__(
        self, robot: SimRobot, clock: Callable[[], float], build_dir: Path | None = None
    ) -> None:
        build = build_dir or default_firmware_build()
        self.elf = build / "csm-firmware.elf"
        self.harness = build / "simavr-harness"
        for path in (self.elf, self.harness):
            if not path.is_file():
                raise FileNotFoundError(
                    f"{path} is not built: run `make -C firmware all harness` (needs gcc-avr, "
                    "avr-libc, simavr, libsimavr-dev and libelf-dev; docs/firmware.md)"
                )
        self.robot = robot
        self.lock = threading.RLock()
        self._clock = clock
        self._dir = tempfile.TemporaryDirectory(prefix="csm-simavr-")
        self.port = str(Path(self._dir.name) / "firmware")
        self._proc: subprocess.Popen[str] | None = None
        self._stderr: IO[str] | None = None
        self._thread: threading.Thread | None = None
        self._origin_s = 0.0  # monotonic time of the loop's time 0, s
        self._samples = 0
        self._last_sim_s = 0.0
        self._last_mono_s: float | None = None
        self._behind_s = 0.0  # wall time the MCU's clock fell behind (lag dropped), s
        self.report = ""

    # -- lifecycle ------------------------------------------------------------------------

    def start(self) -> Self:
        """Switch the board on: stand the robot at the firmware's power-on angle, start
        the harness, wait for its pty and clock, and follow its samples in a thread.

        Raises:
            RuntimeError: the harness did not start (its stderr is in the message).
        """
        if self._proc is not None:
            return self
        offsets = np.asarray(self.robot.true_robot.encoder_offsets, dtype=np.float64)
        theta0 = POWER_ON_ANGLE_RAD - offsets
        with self.lock:
            self.robot.place(theta0)
        self._stderr = tempfile.TemporaryFile("w+", prefix="csm-simavr-stderr-")
        argv = [str(self.harness), str(self.elf), "--link", self.port, "--angles"]
        argv += ["--catch-up", str(CATCH_UP_MS)]
        argv += ["--offset", ",".join(f"{v:.9f}" for v in theta0)]
        self._proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=self._stderr, text=True, bufsize=1
        )
        self._read_header(self._proc)
        self._origin_s = time.monotonic() - self._clock()  # loop time = monotonic − this
        self._thread = threading.Thread(target=self._follow, name="simavr", daemon=True)
        self._thread.start()
        log.info("simavr harness %d: firmware on %s", self._proc.pid, self.port)
        return self

    def _read_header(self, proc: subprocess.Popen[str]) -> float:
        """The harness's ``t0`` (s, monotonic), once it has printed its pty and link."""
        assert proc.stdout is not None
        deadline = time.monotonic() + START_TIMEOUT_S
        timer = threading.Timer(START_TIMEOUT_S, proc.kill)  # a harness that hangs
        timer.start()
        try:
            for line in proc.stdout:
                if line.startswith("t0: "):
                    return float(line[4:])
                if time.monotonic() > deadline:
                    break
        finally:
            timer.cancel()
        self.close()
        raise RuntimeError(f"the simavr harness did not start: {self.report.strip()}")

    def _follow(self) -> None:
        """The harness's samples → the robot's state (the reader thread)."""
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        for line in proc.stdout:
            if not line.startswith("angles "):
                continue  # simavr's own lines
            try:
                sim_s, mono_s, a0, a1, a2 = (float(v) for v in line.split()[1:6])
            except ValueError:
                log.warning("simavr harness: unreadable line %r", line)
                continue
            with self.lock:
                if self._last_mono_s is not None:
                    self._behind_s += max(
                        0.0, (mono_s - self._last_mono_s) - (sim_s - self._last_sim_s)
                    )
                if self.robot.record(mono_s - self._origin_s, (a0, a1, a2)):
                    self._samples += 1
                self._last_sim_s, self._last_mono_s = sim_s, mono_s
        log.info("simavr harness: its output ended")

    def true_time(self) -> float:
        """Time the robot has been moved up to, s (the loop's clock)."""
        with self.lock:
            return self.robot.t

    def status(self) -> dict[str, object]:
        """The harness: running, its simulated time, how far the robot lags and how much
        real time the MCU's clock has fallen behind (a loaded host)."""
        with self.lock:
            proc = self._proc
            return {
                "harness": "simavr",
                "running": proc is not None and proc.poll() is None,
                "port": self.port,
                "samples": self._samples,
                "simulated_s": self._last_sim_s,
                "behind_s": self._behind_s,
                "lag_s": max(0.0, self._clock() - self.robot.t),
            }

    def close(self) -> None:
        """Stop the harness (SIGTERM: it prints its figures) and keep its report."""
        proc, self._proc = self._proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        if self._thread is not None:  # it reads to the end of the harness's output
            self._thread.join(timeout=2.0)
            self._thread = None
        if proc is not None and proc.stdout is not None:
            proc.stdout.close()
        if self._stderr is not None:
            self._stderr.seek(0)
            self.report = self._stderr.read()
            self._stderr.close()
            self._stderr = None
        if os.path.lexists(self.port):
            os.unlink(self.port)
        self._dir.cleanup()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()
