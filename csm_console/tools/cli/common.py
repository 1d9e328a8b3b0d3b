"""What several command groups share: the type of the subcommands' registry and the
simulated world that ``--rig`` and ``--profile`` choose."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, TypeAlias

__all__ = ["SubParsers", "simulated_world"]

SubParsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def simulated_world(args: argparse.Namespace) -> tuple[str, dict[str, Any] | None]:
    """The realism profile and the ``--rig`` file's world overrides (None without one).
    Raises ValueError for a bad or a hardware rig file."""
    if not args.rig:
        return args.profile, None
    from csm_console.app.rigfile import load_rig_file

    rigfile = load_rig_file(Path(args.rig))
    if rigfile.rig.kind == "hardware":
        raise ValueError(f"{args.rig} is a hardware rig: this command runs simulated ones")
    file_profile, _, overrides = rigfile.world_overrides()
    return file_profile or args.profile, overrides
