"""A 1.5 s hop from the paper's start pose, the load carried for half a second: the loop, the
learners, the report and the sweep in seconds instead of the paper scenario's 45 s."""
from __future__ import annotations

from pathlib import Path

HOP_YAML = """\
format: 1
name: hop
points: {S: [0.0, 0.4, -0.9], G: [0.2, 0.5, -1.0]}
start: S
cycle:
  - {hold_s: 0.2}
  - {move_to: G, duration_s: 1.0}
  - {hold_s: 0.3}
load: [{from_s: 0.5, to_s: 1.0}]
"""


def write_hop(folder: Path, name: str = "hop.yaml") -> Path:
    """The hop trajectory as ``folder/name``; returns its path."""
    path = Path(folder) / name
    path.write_text(HOP_YAML)
    return path
