"""The saved pre-plans of one rig: a folder of ``<rig id>-<UTC stamp>.json`` files."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path

from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.math.validation import InputError

__all__ = ["PreplanStore"]

STAMP = "%Y%m%dT%H%M%S"  # the UTC time a pre-plan was saved, in its file name
# what follows the rig id in the name: the stamp, then any suffix a copy was given
STAMP_NAME = r"-\d{8}T\d{6}(?:[-_.][\w.-]*)?\.json"


class PreplanStore:
    """Lists, loads and saves one rig's pre-plans.

    Args:
        folder: where the files live (created on the first save).
        rig_id: the rig's identity; a file of another rig is never listed or loaded.
        camera_ids: the rig's cameras, in order (a pre-plan of other cameras is refused).
    """

    def __init__(self, folder: Path, rig_id: str, camera_ids: tuple[str, ...]) -> None:
        self.folder = folder
        self.rig_id = rig_id
        self.camera_ids = camera_ids

    def names(self) -> list[str]:
        """Saved pre-plan files of this rig, newest first.

        A file is this rig's when its name is ``<rig id>-<stamp>[-suffix].json``: the
        files of a rig whose id begins with this one's (``sim-paper-seed0-3cams`` beside
        ``sim-paper-seed0``) are not listed, although they share the prefix (and would
        sort first)."""
        if not self.folder.is_dir():
            return []
        own = re.compile(re.escape(self.rig_id) + STAMP_NAME)
        names = [f.name for f in self.folder.iterdir() if own.fullmatch(f.name)]
        return sorted(names, reverse=True)

    def load(self, name: str) -> PreplanSamples:
        """The saved pre-plan ``name`` (a file name of :meth:`names`).

        Raises:
            InputError: no such file of this rig, or one that cannot be used (damaged,
                another rig's or other cameras').
        """
        names = self.names()
        if not re.fullmatch(r"[\w.-]+\.json", name) or name not in names:
            raise InputError(f"no saved pre-plan named {name!r}; saved: {names or 'none'}")
        try:
            return PreplanSamples.load(
                self.folder / name, rig_id=self.rig_id, camera_ids=self.camera_ids
            )
        except ValueError as exc:  # the file is the input here: a damaged or foreign one
            raise InputError(f"the saved pre-plan {name} cannot be used: {exc}") from None
        except (AttributeError, KeyError, TypeError) as exc:
            # a part of the file of the wrong shape that PreplanSamples.load does not
            # check itself (e.g. a noise model whose markers are not objects): still
            # the file's fault, not the console's
            raise InputError(
                f"the saved pre-plan {name} cannot be used: it is damaged "
                f"({type(exc).__name__}: {exc})"
            ) from None

    def save(self, samples: PreplanSamples, now: datetime | None = None) -> str:
        """Save ``samples`` as this rig's newest pre-plan; returns its file name."""
        stamp = (now or datetime.now(UTC)).strftime(STAMP)
        name = f"{self.rig_id}-{stamp}.json"
        self.folder.mkdir(parents=True, exist_ok=True)
        samples.save(self.folder / name)
        return name
