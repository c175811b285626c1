"""Re-exports of the proposed controller's compiled functions (fjrun.blocks.controllers.proposed)."""

import fjrun.blocks.loop  # noqa: F401 - compiles the kernels
from fjrun.blocks.controllers.proposed import (  # noqa: F401
    ROWS,
    SCALAR_SIGNALS,
    SIGNALS,
    STATES,
    net_out,
    output,
    rbf,
    rbf_flat,
    update,
)
