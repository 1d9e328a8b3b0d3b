"""``csm-console bench-dynamixel``: the bus time of one Dynamixel cycle (one SYNC WRITE of
Goal Velocity + one SYNC READ of the 11-byte status block of three servos).

Without ``--port`` each line rate is measured against the bus emulator, started as a
separate process (``csm-console emulate-dynamixel --pty --baud B``) so that it does not
share the console's interpreter — like a real bus, whose servos answer on their own.
With ``--port`` it measures a real bus (the servos' torque stays off).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from csm_console.controller.hardware.dynamixel_robot import DynamixelRobot
from csm_console.controller.hardware.dynamixel_table import READ_BLOCK_SIZE, JointConfig

__all__ = ["main", "measure", "wire_bytes"]


def wire_bytes(n_servos: int = 3, read_block: int = READ_BLOCK_SIZE) -> int:
    """Bytes on the wire of one cycle: the SYNC WRITE of 4-byte goals (14 + 5 per
    servo), the SYNC READ instruction (14 + 1 per servo) and one status packet per servo
    (11 + the block), without byte stuffing."""
    return (14 + 5 * n_servos) + (14 + n_servos) + n_servos * (11 + read_block)


def measure(url: str, baudrate: int, seconds: float, ids: Sequence[int]) -> dict[str, Any]:
    """Run the driver's bus thread on ``url`` for ``seconds`` (a cycle every 5 ms) and
    summarise its cycle times, ms."""
    joints = [JointConfig(id=i) for i in ids]
    robot = DynamixelRobot(url, joints, baudrate=baudrate, bus_period_s=0.005)
    robot.connect()
    try:
        time.sleep(seconds)
        t = np.asarray(robot.bus_times()) * 1e3
        status = robot.status()
    finally:
        robot.close()
    return {
        "baudrate": baudrate,
        "cycles": int(t.size),
        "wire_ms": wire_bytes(len(ids)) * 10 / baudrate * 1e3,
        "p10_ms": float(np.percentile(t, 10)),
        "median_ms": float(np.median(t)),
        "p90_ms": float(np.percentile(t, 90)),
        "max_ms": float(t.max()),
        "timeouts": status["timeouts"],
        "crc_errors": status["crc_errors"],
    }


def _emulated(baudrate: int, seconds: float) -> dict[str, Any]:
    cmd = [
        sys.executable,
        "-m",
        "csm_console.tools.cli",
        "emulate-dynamixel",
        "--pty",
        "--baud",
        str(baudrate),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        return measure(path, baudrate, seconds, (1, 2, 3))
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="csm-console bench-dynamixel", description=__doc__)
    parser.add_argument("--port", help="a real bus (default: the emulator, one per rate)")
    parser.add_argument("--baud", default="1000000,4000000", help="comma-separated, bit/s")
    parser.add_argument("--ids", default="1,2,3", help="servo IDs (with --port)")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--json", metavar="PATH", help="write the results as JSON")
    args = parser.parse_args(None if argv is None else list(argv))
    rates = [int(b) for b in args.baud.split(",") if b.strip()]
    ids = [int(i) for i in args.ids.split(",") if i.strip()]
    results = []
    for baud in rates:
        r = (
            measure(args.port, baud, args.seconds, ids)
            if args.port
            else _emulated(baud, args.seconds)
        )
        results.append(r)
        print(
            f"{baud / 1e6:g} Mbit/s: bus cycle p10 {r['p10_ms']:.2f} ms, median "
            f"{r['median_ms']:.2f} ms, p90 {r['p90_ms']:.2f} ms, max {r['max_ms']:.2f} ms "
            f"over {r['cycles']} cycles (wire time {r['wire_ms']:.2f} ms; "
            f"{r['timeouts']} timeouts, {r['crc_errors']} CRC errors)",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0
