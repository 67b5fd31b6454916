"""What the format modules share: the error helper and the flat trajectory layout (D4RL keys)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from sb3_cpl.data.dataset import DatasetError

Arrays = Mapping[str, Any]
TrajectorySource = str | os.PathLike | Mapping[str, Any]

#: The keys of flat trajectory arrays (D4RL layout), one row per step.
TRAJ_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations", "episode_starts")


def format_error(source: str | None, field: str | None, msg: str) -> DatasetError:
    where = f"{source}: " if source else ""
    what = f"field '{field}': " if field else ""
    return DatasetError(f"{where}{what}{msg}")
