"""Re-exports of the DSC controller's compiled functions (fjrun.blocks.controllers.dsc)."""

import fjrun.blocks.loop  # noqa: F401 - compiles the kernels
from fjrun.blocks.controllers.dsc import ROWS, SIGNALS, STATES, output, update  # noqa: F401
