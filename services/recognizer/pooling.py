"""How the S-ST-GCN can pool a window's frames (model.py), in a torch-free module.

The runtime model checks its configuration against `POOLS`, and the training CLI lists them in
`teleop train --help` without importing torch; neither imports the other's package for it.
"""

from __future__ import annotations

POOLS = ("mean", "position")
DEFAULT_POOL = "position"  # a new model's; a fine-tune keeps its checkpoint's
